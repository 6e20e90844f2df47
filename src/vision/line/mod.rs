//! Laser-line extraction: clean-up (background removal, binarise, dilate, area filter),
//! Steger's sub-pixel centrelines with exact refinement and curvature-bias correction,
//! linking into ordered polylines. Owns only image-to-2D-line work; knows no geometry,
//! calibration or device (ROIs come from the caller).
//!
//! API (stable, used by the measure stage):
//! ```ignore
//! let view = ImageView::new(&pixels_u8, width, height, width)?;     // u8, u16 or f32
//! let region = Region::rect(x, y, w, h);                            // optional .with_mask(&mask)
//! let params = ExtractParams::for_width(line_width_px);           // FWHM of the laser, px
//! let mut ex = LineExtractor::new(params)?;                       // reuse across frames
//! let lines: Vec<Polyline> = ex.extract(&view, &region, None)?;   // Some(&laser_off) subtracts it
//! ex.extract_into(&view, &region, None, &mut lines)?;             // same, reusing `lines`' buffers
//! let stats: &ExtractStats = ex.stats();                          // per-stage timings (us)
//! // or one-shot: extract_lines(&view, &region, None, &params)?
//! ```
//! Points are in full-image pixels (pixel centres at integers), ordered along each line;
//! polylines run left to right (or top to bottom if steeper than 45 deg), sorted by start.

mod cleanup;
pub mod image;
mod link;
mod steger;

pub use image::{ImageView, Region, Sample};

use std::time::Instant;

/// One sub-pixel centreline point of a laser line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinePoint {
    /// Column, full-sensor pixels (pixel centres at integers).
    pub u: f64,
    /// Row, full-sensor pixels.
    pub v: f64,
    /// Unit normal across the line (u, v components).
    pub normal: [f64; 2],
    /// Estimated line width (full width), pixels.
    pub width_px: f64,
    /// Line strength: magnitude of the second directional derivative across the line.
    pub strength: f64,
}

/// An ordered polyline of centreline points, one laser profile or a piece of it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Polyline {
    /// Points in order along the line.
    pub points: Vec<LinePoint>,
}

impl Polyline {
    /// Length along the polyline, pixels.
    pub fn length_px(&self) -> f64 {
        self.points
            .windows(2)
            .map(|w| ((w[1].u - w[0].u).powi(2) + (w[1].v - w[0].v).powi(2)).sqrt())
            .sum()
    }
}

/// Errors of line extraction: bad image buffers, regions or parameters.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ExtractError {
    /// The image has no pixels.
    #[error("image is empty ({width}x{height} pixels)")]
    EmptyImage {
        /// Width given.
        width: usize,
        /// Height given.
        height: usize,
    },
    /// Row or pixel stride cannot hold the width.
    #[error("row stride {row_stride} with pixel stride {pixel_stride} cannot hold {width} pixels per row")]
    BadStride {
        /// Width given.
        width: usize,
        /// Row stride given (samples).
        row_stride: usize,
        /// Pixel stride given (samples).
        pixel_stride: usize,
    },
    /// The pixel slice is shorter than width/height/stride require.
    #[error("image buffer holds {len} samples, {needed} needed for {width}x{height}")]
    BufferTooSmall {
        /// Samples in the slice.
        len: usize,
        /// Samples needed.
        needed: usize,
        /// Width given.
        width: usize,
        /// Height given.
        height: usize,
    },
    /// The region is empty or leaves the image.
    #[error("region {width}x{height} at ({x}, {y}) is empty or outside the {image_width}x{image_height} image")]
    RegionOutside {
        /// Region left column.
        x: usize,
        /// Region top row.
        y: usize,
        /// Region width.
        width: usize,
        /// Region height.
        height: usize,
        /// Image width.
        image_width: usize,
        /// Image height.
        image_height: usize,
    },
    /// The region mask does not match the rectangle.
    #[error("region mask holds {len} bytes, expected width*height = {expected}")]
    MaskSize {
        /// Bytes in the mask.
        len: usize,
        /// Bytes expected.
        expected: usize,
    },
    /// The laser-off background frame differs in size from the image.
    #[error("background frame is {bg_width}x{bg_height}, image is {width}x{height}")]
    BackgroundSize {
        /// Background width.
        bg_width: usize,
        /// Background height.
        bg_height: usize,
        /// Image width.
        width: usize,
        /// Image height.
        height: usize,
    },
    /// A parameter is out of its range.
    #[error("extraction parameter {name} = {value} is invalid: expected {expected}")]
    BadParam {
        /// Parameter name.
        name: &'static str,
        /// Value given.
        value: f64,
        /// What was expected.
        expected: &'static str,
    },
}

/// Extraction parameters. Contrast thresholds are in input DN (after background removal).
#[derive(Debug, Clone, PartialEq)]
pub struct ExtractParams {
    /// Expected laser line width (FWHM of its cross profile), pixels.
    pub line_width_px: f64,
    /// Gaussian sigma, pixels; `None` = max(1.2, line_width_px / (2 sqrt(3))): Steger's
    /// sigma >= w / sqrt(3) for a bar of half-width w = line_width_px / 2.
    pub sigma_px: Option<f64>,
    /// Clean-up: a pixel is laser if it exceeds the background by this, DN.
    pub binarise_dn: f64,
    /// Clean-up: remove a local background by a white top-hat of this radius, pixels
    /// (must exceed half the line width); `None` = no top-hat.
    pub top_hat_px: Option<usize>,
    /// Clean-up: laser pixels closer than 2 dilate_px + 1 (Chebyshev) belong to one component
    /// for the area filter, as after a dilation by this radius, pixels; `None` = ceil(line width) + 1.
    pub dilate_px: Option<usize>,
    /// The Steger filters run on the kept laser pixels dilated by this radius, pixels.
    pub search_px: usize,
    /// Clean-up: components with fewer laser pixels than this are dropped (speckle, glints).
    pub min_area_px: usize,
    /// Hysteresis low threshold, as the peak contrast (DN) of a Gaussian line of the expected width.
    pub low_contrast_dn: f64,
    /// Hysteresis high threshold (seeds), same unit as `low_contrast_dn`.
    pub high_contrast_dn: f64,
    /// Polylines shorter than this are dropped, pixels.
    pub min_length_px: f64,
    /// Gaps up to this are bridged when the two ends face each other, pixels (0 = never).
    pub max_gap_px: f64,
    /// Largest change of the normal between linked neighbours, degrees.
    pub max_turn_deg: f64,
    /// Correct the curvature bias of the smoothed centreline (needed for sub-0.05 px accuracy).
    pub bias_correction: bool,
    /// Clean-up by ridge contrast: a pixel is laser if it exceeds both its neighbours this many
    /// pixels away (left and right, or above and below) by `binarise_dn`, so a step (one falling
    /// side) never passes and no background model is needed; `None` = plain threshold.
    pub ridge_px: Option<usize>,
    /// Profile test: a point is a ridge point if the smaller of its two side falls (centre minus
    /// the image 3 S beside the line, S the profile's sigma) is at least this fraction of the
    /// larger; a chain with fewer than half ridge points is an edge and dropped (0 = no test).
    pub min_side_ratio: f64,
    /// Chains shorter than this are dropped before gap bridging, pixels.
    pub min_piece_px: f64,
    /// Lines whose median width lies outside [w / ratio, w * ratio] (w = `line_width_px`) are
    /// dropped: a ridge much wider or narrower than the laser is something else (0 = no test).
    pub max_width_ratio: f64,
    /// Half-size of the sampled derivative kernels, in sigmas (3.5 keeps the sub-0.05 px
    /// accuracy; 3 is enough for photographs and filters ~20 % faster).
    pub kernel_sigmas: f64,
    /// Per-frame work bound: at most this many pixels are filtered (the largest clean-up
    /// components first); hitting it is reported in [`ExtractStats::work_capped`].
    pub max_work_px: usize,
}

impl Default for ExtractParams {
    fn default() -> Self {
        Self::for_width(5.0)
    }
}

impl ExtractParams {
    /// Defaults for a line of the given FWHM (pixels), on an 8-bit scale.
    pub fn for_width(line_width_px: f64) -> Self {
        Self {
            line_width_px,
            sigma_px: None,
            binarise_dn: 25.0,
            top_hat_px: None,
            dilate_px: None,
            search_px: 1,
            min_area_px: 20,
            low_contrast_dn: 8.0,
            high_contrast_dn: 20.0,
            min_length_px: 10.0,
            max_gap_px: 0.0,
            max_turn_deg: 40.0,
            bias_correction: true,
            ridge_px: None,
            min_side_ratio: 0.0,
            min_piece_px: 0.0,
            max_width_ratio: 0.0,
            max_work_px: 4_000_000,
            kernel_sigmas: 3.5,
        }
    }

    /// The rig family: the probe's own frames (dark ground, one bright line per region, the
    /// regions from the calibration). The same as [`ExtractParams::for_width`].
    pub fn rig(line_width_px: f64) -> Self {
        Self::for_width(line_width_px)
    }

    /// The photograph family: any image of a laser line (uneven light, texture, printed
    /// patterns, faint or broken stretches), 8-bit scale. Clean-up by ridge contrast (5 DN
    /// above both sides), low hysteresis (4/12 DN), edges rejected by their one-sided profile,
    /// pieces of 8 px kept for bridging gaps up to 12 line widths (min 24 px) along the line,
    /// lines of 10 line widths (min 40 px) and of 1/1.8 to 1.8 times the line width reported;
    /// at most 50 000 filtered pixels per pixel of line width (min 150 000) per frame.
    pub fn photo(line_width_px: f64) -> Self {
        let w = line_width_px;
        Self {
            binarise_dn: 5.0,
            min_area_px: 8,
            low_contrast_dn: 4.0,
            high_contrast_dn: 12.0,
            min_length_px: (10.0 * w).max(40.0),
            max_gap_px: (12.0 * w).max(24.0),
            ridge_px: Some((0.75 * w).ceil() as usize + 1),
            min_side_ratio: 0.35,
            min_piece_px: 8.0,
            max_width_ratio: 1.8,
            max_work_px: (50_000.0 * w.max(3.0)) as usize,
            kernel_sigmas: 3.0,
            ..Self::for_width(w)
        }
    }

    /// The Gaussian sigma used, pixels: Steger's w / sqrt 3 (w = FWHM / 2), kept within
    /// [1.2, 2.5] px. The upper cap is for Gaussian laser profiles, which stay ridges under any
    /// smoothing (Steger's bound is for bar profiles); wider smoothing only rounds tooth corners.
    pub fn sigma(&self) -> f64 {
        self.sigma_px
            .unwrap_or_else(|| (self.line_width_px / (2.0 * 3f64.sqrt())).clamp(1.2, 2.5))
    }

    fn validate(&self) -> Result<(), ExtractError> {
        let check = |name, value: f64, ok: bool, expected| {
            if ok && value.is_finite() {
                Ok(())
            } else {
                Err(ExtractError::BadParam {
                    name,
                    value,
                    expected,
                })
            }
        };
        check(
            "line_width_px",
            self.line_width_px,
            self.line_width_px > 0.0 && self.line_width_px <= 40.0,
            "0 < width <= 40 px",
        )?;
        let s = self.sigma();
        check(
            "sigma_px",
            s,
            (0.7..=12.0).contains(&s),
            "0.7 <= sigma <= 12 px",
        )?;
        check("binarise_dn", self.binarise_dn, true, "a finite number")?;
        check(
            "low_contrast_dn",
            self.low_contrast_dn,
            self.low_contrast_dn > 0.0,
            "> 0",
        )?;
        check(
            "high_contrast_dn",
            self.high_contrast_dn,
            self.high_contrast_dn >= self.low_contrast_dn,
            ">= low_contrast_dn",
        )?;
        check(
            "max_turn_deg",
            self.max_turn_deg,
            self.max_turn_deg > 0.0 && self.max_turn_deg <= 90.0,
            "0 < turn <= 90 deg",
        )?;
        check(
            "min_length_px",
            self.min_length_px,
            self.min_length_px >= 0.0,
            ">= 0",
        )?;
        check(
            "max_gap_px",
            self.max_gap_px,
            self.max_gap_px >= 0.0,
            ">= 0",
        )?;
        check(
            "min_side_ratio",
            self.min_side_ratio,
            (0.0..=1.0).contains(&self.min_side_ratio),
            "0 <= ratio <= 1",
        )?;
        check(
            "max_width_ratio",
            self.max_width_ratio,
            self.max_width_ratio == 0.0 || self.max_width_ratio >= 1.0,
            "0 (off) or >= 1",
        )?;
        check(
            "min_piece_px",
            self.min_piece_px,
            self.min_piece_px >= 0.0,
            ">= 0",
        )?;
        check(
            "kernel_sigmas",
            self.kernel_sigmas,
            (2.5..=5.0).contains(&self.kernel_sigmas),
            "2.5 <= kernel half-size <= 5 sigma",
        )?;
        if let Some(r) = self.ridge_px {
            check("ridge_px", r as f64, (1..=64).contains(&r), "1..=64 px")?;
        }
        Ok(())
    }

    /// Second-derivative magnitude of a Gaussian line of peak contrast `dn` and the
    /// expected width, smoothed with sigma: dn * s / (s^2 + sigma^2)^(3/2).
    fn contrast_to_strength(&self, dn: f64) -> f64 {
        let s = self.line_width_px / 2.354_820_045;
        let sig = self.sigma();
        dn * s / (s * s + sig * sig).powf(1.5)
    }
}

/// Per-stage timings and counts of the last extraction.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ExtractStats {
    /// Clean-up (copy, background, binarise, dilate, area filter), microseconds.
    pub cleanup_us: f64,
    /// Masked Gaussian derivative filters and Steger points, microseconds.
    pub filter_us: f64,
    /// Linking into chains, microseconds.
    pub link_us: f64,
    /// Sub-pixel refinement, width, bias correction, gap bridging, microseconds.
    pub refine_us: f64,
    /// Pixels filtered (mask size).
    pub filtered_px: usize,
    /// Runs (row pieces) the filtered pixels form.
    pub filter_runs: usize,
    /// Steger candidate points found.
    pub candidates: usize,
    /// Components dropped by the area filter.
    pub dropped_components: usize,
    /// Chains dropped by the profile test (edges: one falling side).
    pub dropped_edges: usize,
    /// Lines dropped for their width (see `max_width_ratio`).
    pub dropped_width: usize,
    /// Gaps bridged.
    pub bridges: usize,
    /// The work bound (`max_work_px`) was hit: the smallest clean-up components were left out.
    pub work_capped: bool,
}

/// The spare polyline with the largest point buffer (a new, empty one when there is none):
/// regions of one extractor trade their polylines through the spares, and handing the biggest
/// buffer to each new piece lets the buffers settle when the number of pieces changes from
/// frame to frame (rather than a small buffer growing again every frame).
pub(crate) fn take_spare(spare: &mut Vec<Polyline>) -> Polyline {
    let best = spare
        .iter()
        .enumerate()
        .max_by_key(|(_, p)| p.points.capacity())
        .map(|(i, _)| i);
    match best {
        Some(i) => spare.swap_remove(i),
        None => Polyline::default(),
    }
}

/// What a polyline is, beyond its points: its width and contrast along it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LineInfo {
    /// Median estimated width (FWHM) of its points, pixels.
    pub width_px: f64,
    /// Mean contrast of its points above the image beside the line (3 S either side), DN.
    pub contrast_dn: f64,
    /// Fraction of its points whose profile has two falling sides (see `min_side_ratio`).
    pub ridge_fraction: f64,
}

/// A reusable laser-line extractor: parameters, kernels and scratch buffers.
#[derive(Debug)]
pub struct LineExtractor {
    params: ExtractParams,
    kernels: steger::Kernels,
    work: cleanup::Work,
    tmp_f: Vec<f32>,
    tmp_f2: Vec<f32>,
    sparse: cleanup::Sparse,
    patch: Vec<f32>,
    fs: steger::FilterScratch,
    cands: Vec<steger::Candidate>,
    index: Vec<u32>,
    chains: link::Chains,
    bias: BiasScratch,
    /// Polylines not handed out, kept with their point buffers for the next lines.
    spare: Vec<Polyline>,
    /// Profile sums of the lines being built, parallel to them.
    acc: Vec<link::ProfileAcc>,
    /// What each of the last lines is, parallel to them.
    info: Vec<LineInfo>,
    widths: Vec<f64>,
    bridge: link::Bridger,
    stats: ExtractStats,
}

impl LineExtractor {
    /// An extractor with checked parameters.
    pub fn new(params: ExtractParams) -> Result<Self, ExtractError> {
        params.validate()?;
        let kernels = steger::Kernels::new(params.sigma(), params.kernel_sigmas);
        Ok(Self {
            params,
            kernels,
            work: Default::default(),
            tmp_f: Vec::new(),
            tmp_f2: Vec::new(),
            sparse: Default::default(),
            patch: Vec::new(),
            fs: Default::default(),
            cands: Vec::new(),
            index: Vec::new(),
            chains: Default::default(),
            bias: Default::default(),
            spare: Vec::new(),
            acc: Vec::new(),
            info: Vec::new(),
            widths: Vec::new(),
            bridge: Default::default(),
            stats: Default::default(),
        })
    }

    /// The parameters in use.
    pub fn params(&self) -> &ExtractParams {
        &self.params
    }

    /// Width, contrast and profile of each line of the last extraction, in the lines' order.
    pub fn line_info(&self) -> &[LineInfo] {
        &self.info
    }

    /// Timings and counts of the last call to [`LineExtractor::extract`].
    pub fn stats(&self) -> &ExtractStats {
        &self.stats
    }

    /// Extracts the laser lines in `region` of `img`; `background` (a laser-off frame of
    /// the same size) is subtracted first if given.
    pub fn extract<T: Sample>(
        &mut self,
        img: &ImageView<T>,
        region: &Region,
        background: Option<&ImageView<T>>,
    ) -> Result<Vec<Polyline>, ExtractError> {
        let mut lines = Vec::new();
        self.extract_into(img, region, background, &mut lines)?;
        Ok(lines)
    }

    /// As [`LineExtractor::extract`], but the lines replace the content of `lines`, whose
    /// polylines and point buffers are reused (with the extractor's spares): called per frame
    /// with the last frame's lines it allocates nothing once the buffers have grown. On error
    /// `lines` is left empty.
    pub fn extract_into<T: Sample>(
        &mut self,
        img: &ImageView<T>,
        region: &Region,
        background: Option<&ImageView<T>>,
        lines: &mut Vec<Polyline>,
    ) -> Result<(), ExtractError> {
        if let Err(e) = Self::check_inputs(img, region, background) {
            self.spare.append(lines);
            self.info.clear();
            return Err(e);
        }
        let p = &self.params;
        let t0 = Instant::now();
        let (rw, rh) = (region.width, region.height);
        let r = self.kernels.r;
        let margin = r + 3;
        let dense = if let Some(th) = p.top_hat_px {
            self.work.fill(img, background, region, margin);
            self.work.top_hat(th, &mut self.tmp_f, &mut self.tmp_f2);
            true
        } else {
            false
        };
        let src = if dense {
            cleanup::Src::Dense(&self.work)
        } else {
            cleanup::Src::Image {
                img,
                bg: background,
                x0: region.x,
                y0: region.y,
            }
        };
        match p.ridge_px {
            Some(d) => self
                .sparse
                .threshold_ridge(&src, region, p.binarise_dn as f32, d),
            None => self.sparse.threshold(&src, region, p.binarise_dn as f32),
        }
        let dil_r = p.dilate_px.unwrap_or(p.line_width_px.ceil() as usize + 1);
        let (_, dropped) = self.sparse.area_filter(dil_r, p.min_area_px);
        let work_capped = self.sparse.cap_work(p.search_px, p.max_work_px);
        self.sparse.filter_set(p.search_px, region);
        let t1 = Instant::now();
        let low = p.contrast_to_strength(p.low_contrast_dn) as f32;
        let high = p.contrast_to_strength(p.high_contrast_dn) as f32;
        if self.index.len() < rw * rh {
            self.index.resize(rw * rh, u32::MAX);
        }
        let filtered = steger::candidates(
            &src,
            &self.sparse.filter,
            rw,
            &self.kernels,
            low,
            &mut self.fs,
            &mut self.cands,
            &mut self.index,
        );
        let t2 = Instant::now();
        link::link(
            &self.cands,
            &self.index,
            rw,
            rh,
            high,
            (p.max_turn_deg as f32).to_radians(),
            &mut self.chains,
        );
        let t3 = Instant::now();
        // Refine chain after chain into lines[kept], reusing the polylines already there
        // (last frame's) and then the spares; a rejected one is overwritten by the next chain.
        // The length and profile filters run here, before any gap bridging.
        let min_piece = p.min_piece_px.max(0.5 * p.min_length_px.min(4.0));
        let mut kept = 0;
        let mut dropped_edges = 0;
        self.acc.clear();
        for k in 0..self.chains.len() {
            let chain = self.chains.chain(k);
            // Candidates sit about one per pixel of line: a chain of fewer than half the piece
            // length cannot make a piece, and is not refined.
            if chain.len() < 2 || (chain.len() as f64) < 0.8 * p.min_piece_px {
                continue;
            }
            if kept == lines.len() {
                lines.push(take_spare(&mut self.spare));
            }
            let pl = &mut lines[kept];
            let acc = refine_chain(
                &src,
                &self.cands,
                &self.kernels,
                p.bias_correction,
                p.min_side_ratio,
                chain,
                region,
                margin,
                &mut self.patch,
                &mut self.bias,
                &mut pl.points,
            );
            if pl.points.len() < 2 || pl.length_px() < min_piece {
                continue;
            }
            if p.min_side_ratio > 0.0 && 2 * acc.ridge_n < acc.n {
                dropped_edges += 1;
                continue;
            }
            self.acc.push(acc);
            kept += 1;
        }
        self.spare.extend(lines.drain(kept..));
        // Back to all-empty for the next call.
        for c in &self.cands {
            self.index[c.j as usize * rw + c.i as usize] = u32::MAX;
        }
        let bridges = self
            .bridge
            .bridge(lines, &mut self.acc, p.max_gap_px, &mut self.spare);
        // Drop the short ones and those of the wrong width in order (as `retain`), keeping
        // their buffers.
        self.info.clear();
        let (w_lo, w_hi) = if p.max_width_ratio > 0.0 {
            (
                p.line_width_px / p.max_width_ratio,
                p.line_width_px * p.max_width_ratio,
            )
        } else {
            (0.0, f64::INFINITY)
        };
        let mut dropped_width = 0;
        let mut i = 0;
        while i < lines.len() {
            let l = &lines[i];
            let a = self.acc[i];
            self.widths.clear();
            self.widths
                .extend(l.points.iter().map(|q| q.width_px).filter(|w| *w > 0.0));
            let width_px = if self.widths.is_empty() {
                0.0
            } else {
                let m = self.widths.len() / 2;
                *self
                    .widths
                    .select_nth_unstable_by(m, |a, b| a.total_cmp(b))
                    .1
            };
            let long = l.length_px() >= p.min_length_px;
            let width_ok = (w_lo..=w_hi).contains(&width_px);
            if long && width_ok {
                self.info.push(LineInfo {
                    width_px,
                    contrast_dn: a.contrast_sum / a.n.max(1) as f64,
                    ridge_fraction: a.ridge_n as f64 / a.n.max(1) as f64,
                });
                i += 1;
            } else {
                dropped_width += (long && !width_ok) as usize;
                self.spare.push(lines.remove(i));
                self.acc.remove(i);
            }
        }
        link::orient_and_sort(lines, &mut self.info);
        let t4 = Instant::now();
        let us = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e6;
        self.stats = ExtractStats {
            cleanup_us: us(t0, t1),
            filter_us: us(t1, t2),
            link_us: us(t2, t3),
            refine_us: us(t3, t4),
            filtered_px: filtered,
            filter_runs: self.sparse.filter.runs.len(),
            candidates: self.cands.len(),
            dropped_components: dropped,
            dropped_edges,
            dropped_width,
            bridges,
            work_capped,
        };
        Ok(())
    }

    /// The region inside the image and the background of the image's size.
    fn check_inputs<T: Sample>(
        img: &ImageView<T>,
        region: &Region,
        background: Option<&ImageView<T>>,
    ) -> Result<(), ExtractError> {
        region.check(img.width(), img.height())?;
        if let Some(b) = background {
            if b.width() != img.width() || b.height() != img.height() {
                return Err(ExtractError::BackgroundSize {
                    bg_width: b.width(),
                    bg_height: b.height(),
                    width: img.width(),
                    height: img.height(),
                });
            }
        }
        Ok(())
    }
}

/// Reusable buffers of the curvature-bias correction.
#[derive(Debug, Default)]
struct BiasScratch {
    /// The uncorrected points (u, v).
    orig: Vec<(f64, f64)>,
    /// Arc length at each point.
    s: Vec<f64>,
}

/// Exact Newton refinement of each chain point, width, strength, curvature-bias correction;
/// replaces `out`'s content with the image-coordinate points. Returns the chain's profile
/// sums (contrast, points with two falling sides by `side_ratio`).
#[allow(clippy::too_many_arguments)]
fn refine_chain<T: Sample>(
    src: &cleanup::Src<'_, '_, T>,
    cands: &[steger::Candidate],
    kernels: &steger::Kernels,
    bias_correction: bool,
    side_ratio: f64,
    chain: &[u32],
    region: &Region,
    margin: usize,
    patch: &mut Vec<f32>,
    bias: &mut BiasScratch,
    out: &mut Vec<LinePoint>,
) -> link::ProfileAcc {
    let sigma = kernels.sigma;
    let r = kernels.r;
    let (rw, rh) = (region.width, region.height);
    let sample = |x: f64, y: f64, patch: &mut Vec<f32>| -> Option<f64> {
        // Nearest pixel (round half up), if within the region plus the margin.
        let (i, j) = (cleanup::floor_i(x + 0.5), cleanup::floor_i(y + 0.5));
        let m = margin as isize;
        if i < -m || j < -m || i >= (rw + margin) as isize || j >= (rh + margin) as isize {
            return None;
        }
        patch.resize(1, 0.0);
        src.fill(j, i, patch);
        Some(patch[0] as f64)
    };
    out.clear();
    let mut acc = link::ProfileAcc::default();
    for &ci in chain {
        let c = cands[ci as usize];
        let (mut px, mut py) = (c.x as f64, c.y as f64);
        // One exact Newton step from Steger's point (the sampled-kernel Taylor step
        // errs by up to ~x^3/S^2 near the pixel border): the continuous Gaussian jet at
        // the point gives the first and second directional derivatives there.
        let Some(j) = steger::jet_at(src, rw, rh, margin, sigma, r, px, py, patch) else {
            continue;
        };
        let (lambda, mut nx, mut ny) = steger::eig_min(j[3], j[4], j[5]);
        if lambda >= 0.0 {
            continue;
        }
        let t = -(j[1] * nx + j[2] * ny) / lambda;
        if t.abs() > 1.0 {
            continue;
        }
        px += t * nx;
        py += t * ny;
        // Keep normals consistently oriented along the chain.
        if let Some(prev) = out.last() {
            if prev.normal[0] * nx + prev.normal[1] * ny < 0.0 {
                nx = -nx;
                ny = -ny;
            }
        }
        // Width: S^2 = -(r - b) / r'' for a Gaussian profile, b = background beside the
        // line (raw samples 3 S either side).
        let s_tot = (-j[0] / lambda).max(sigma * sigma).sqrt();
        let off = 3.0 * s_tot;
        let b1 = sample(px + off * nx, py + off * ny, patch);
        let b2 = sample(px - off * nx, py - off * ny, patch);
        let b = match (b1, b2) {
            (Some(a), Some(b)) => 0.5 * (a + b),
            (Some(a), None) | (None, Some(a)) => a,
            (None, None) => 0.0,
        };
        if let Some(c) = sample(px, py, patch) {
            // Two falling sides (a ridge), not one (an edge): the smaller fall at least
            // `side_ratio` of the larger.
            let falls = [b1.map(|v| c - v), b2.map(|v| c - v)];
            let (lo, hi) = match falls {
                [Some(a), Some(b)] => (a.min(b), a.max(b)),
                [Some(a), None] | [None, Some(a)] => (a, a),
                [None, None] => (0.0, 0.0),
            };
            acc.n += 1;
            acc.contrast_sum += c - b;
            if lo > 0.0 && lo >= side_ratio * hi {
                acc.ridge_n += 1;
            }
        }
        let s2 = -(j[0] - b) / lambda - sigma * sigma;
        let width_px = if s2 > 0.0 {
            2.354_820_045 * s2.sqrt()
        } else {
            0.0
        };
        out.push(LinePoint {
            u: px + region.x as f64,
            v: py + region.y as f64,
            normal: [nx, ny],
            width_px,
            strength: -lambda,
        });
    }
    if bias_correction {
        correct_curvature_bias(out, sigma, bias);
    }
    acc
}

/// Curvature-bias correction. Smoothing a line of curvature kappa with a Gaussian of sigma
/// moves the ridge of the smoothed image towards the centre of curvature by sigma^2 kappa / 2
/// (first order in kappa; the 2D smoothing exp(sigma^2/2 Laplacian) in polar coordinates
/// adds (sigma^2 / 2R) d/dr to the 1D-smoothed profile). The ridge is moved back by that,
/// with kappa from a local quadratic fit over +-max(2 sigma, 3) px of arc.
fn correct_curvature_bias(pts: &mut [LinePoint], sigma: f64, scratch: &mut BiasScratch) {
    let n = pts.len();
    if n < 5 {
        return;
    }
    let half = (2.0 * sigma).max(3.0);
    let BiasScratch { orig, s } = scratch;
    orig.clear();
    orig.extend(pts.iter().map(|p| (p.u, p.v)));
    // Arc length.
    s.clear();
    s.resize(n, 0.0);
    for i in 1..n {
        s[i] = s[i - 1]
            + ((orig[i].0 - orig[i - 1].0).powi(2) + (orig[i].1 - orig[i - 1].1).powi(2)).sqrt();
    }
    let mut lo = 0;
    let mut hi = 0;
    for i in 0..n {
        while s[i] - s[lo] > half {
            lo += 1;
        }
        while hi + 1 < n && s[hi + 1] - s[i] <= half {
            hi += 1;
        }
        if hi - lo < 4 || s[hi] - s[lo] < half {
            continue;
        }
        // Local frame: tangent t = (-ny, nx), normal n.
        let (nx, ny) = (pts[i].normal[0], pts[i].normal[1]);
        let (tx, ty) = (-ny, nx);
        let (cx, cy) = orig[i];
        // Least squares d = a + b x + c x^2 with x along t, d along n.
        let mut m = [[0f64; 3]; 3];
        let mut rhs = [0f64; 3];
        for &(u, v) in &orig[lo..=hi] {
            let (du, dv) = (u - cx, v - cy);
            let x = du * tx + dv * ty;
            let d = du * nx + dv * ny;
            let f = [1.0, x, x * x];
            for a in 0..3 {
                for b in 0..3 {
                    m[a][b] += f[a] * f[b];
                }
                rhs[a] += f[a] * d;
            }
        }
        let Some(sol) = solve3(m, rhs) else { continue };
        let (b, c) = (sol[1], sol[2]);
        // Curvature towards +n: d'' / (1 + d'^2)^(3/2) at x = 0.
        let kappa = 2.0 * c / (1.0 + b * b).powf(1.5);
        let shift = -0.5 * sigma * sigma * kappa;
        pts[i].u += shift * nx;
        pts[i].v += shift * ny;
    }
}

fn solve3(m: [[f64; 3]; 3], r: [f64; 3]) -> Option<[f64; 3]> {
    let det = |a: [[f64; 3]; 3]| {
        a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
            - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
            + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0])
    };
    let d = det(m);
    if d.abs() < 1e-12 {
        return None;
    }
    let mut out = [0.0; 3];
    for (k, o) in out.iter_mut().enumerate() {
        let mut a = m;
        for row in 0..3 {
            a[row][k] = r[row];
        }
        *o = det(a) / d;
    }
    Some(out)
}

/// One-shot extraction with fresh buffers (see [`LineExtractor`] to reuse them).
pub fn extract_lines<T: Sample>(
    img: &ImageView<T>,
    region: &Region,
    background: Option<&ImageView<T>>,
    params: &ExtractParams,
) -> Result<Vec<Polyline>, ExtractError> {
    LineExtractor::new(params.clone())?.extract(img, region, background)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 200x80 frame: a sloped line with a 6 px gap (its two pieces) and a short flat line
    /// below, Gaussian cross profiles of FWHM 4 px on a 10 DN background.
    fn frame() -> Vec<u8> {
        let (w, h) = (200usize, 80usize);
        let s = 4.0 / 2.354_820_045;
        let mut px = vec![10u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let xf = x as f64;
                let mut v = 10.0;
                if !(95.0..101.0).contains(&xf) && (10.0..190.0).contains(&xf) {
                    let d = y as f64 - (20.0 + 0.1 * xf);
                    v += 150.0 * (-0.5 * d * d / (s * s)).exp();
                }
                if (40.0..120.0).contains(&xf) {
                    let d = y as f64 - 60.0;
                    v += 120.0 * (-0.5 * d * d / (s * s)).exp();
                }
                px[y * w + x] = v.min(255.0) as u8;
            }
        }
        px
    }

    #[test]
    fn extract_into_reused_buffers_gives_what_a_fresh_extraction_gives() {
        let px = frame();
        let view = ImageView::new(&px, 200, 80, 200).expect("view");
        let region = Region::full(200, 80);
        let mut p = ExtractParams::for_width(4.0);
        p.max_gap_px = 10.0;
        p.top_hat_px = Some(5);
        let fresh = extract_lines(&view, &region, None, &p).expect("fresh extraction");
        assert!(fresh.len() >= 2, "{} lines found", fresh.len());
        let mut ex = LineExtractor::new(p).expect("params");
        // Stale content: more polylines than lines, with points of their own.
        let stale = Polyline {
            points: vec![fresh[0].points[0]; 500],
        };
        let mut lines = vec![stale.clone(), stale.clone(), stale];
        for _ in 0..3 {
            ex.extract_into(&view, &region, None, &mut lines)
                .expect("extraction into reused buffers");
            assert!(lines == fresh, "reused buffers changed the lines");
        }
        let outside = Region::rect(190, 0, 20, 10);
        assert!(ex.extract_into(&view, &outside, None, &mut lines).is_err());
        assert!(lines.is_empty(), "left empty on error");
        ex.extract_into(&view, &region, None, &mut lines)
            .expect("extraction after an error");
        assert!(lines == fresh, "lines after an error differ");
    }
}
