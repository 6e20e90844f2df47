//! The `extract` workflow: the laser-line extractor alone on any image (a technician checking a
//! new rig's frames): the colour channel where the line stands out most and the line width
//! estimated from the image unless given, one parameter family, and a serialisable report.

use crate::vision::line::{ExtractError, ExtractParams, ImageView, LineExtractor, Region};
use image::{Rgb, RgbImage};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Version of the [`ExtractReport`] layout.
pub const EXTRACT_FORMAT_VERSION: u32 = 1;

/// Errors of the extract workflow.
#[derive(Debug, thiserror::Error)]
pub enum ExtractAppError {
    /// The image cannot be read or decoded.
    #[error("cannot read image {path}: {source}")]
    Read {
        /// The image file.
        path: PathBuf,
        /// Why.
        source: image::ImageError,
    },
    /// The region of interest is empty or leaves the image.
    #[error("--roi {x},{y},{width},{height} is empty or leaves the {image_width}x{image_height} image {path}")]
    Roi {
        /// Left column.
        x: usize,
        /// Top row.
        y: usize,
        /// Width.
        width: usize,
        /// Height.
        height: usize,
        /// Image width.
        image_width: usize,
        /// Image height.
        image_height: usize,
        /// The image file.
        path: PathBuf,
    },
    /// The line width is not a usable number of pixels.
    #[error("--line-width-px {0} is invalid: expected 1 to 40 pixels")]
    LineWidth(f64),
    /// The extractor refused its input.
    #[error("extracting lines from {path}: {source}")]
    Extract {
        /// The image file.
        path: PathBuf,
        /// Why.
        source: ExtractError,
    },
    /// The overlay file exists and may not be replaced.
    #[error("overlay {0} exists (use --force to replace it)")]
    OverlayExists(PathBuf),
    /// The overlay cannot be encoded or written.
    #[error("cannot write overlay {path}: {reason}")]
    OverlayWrite {
        /// The overlay file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

/// The image channel the extractor reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Channel {
    /// Red.
    R,
    /// Green.
    G,
    /// Blue.
    B,
    /// Luma (0.299 R + 0.587 G + 0.114 B), or the grey of a greyscale image.
    Luma,
}

impl std::str::FromStr for Channel {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "r" => Ok(Channel::R),
            "g" => Ok(Channel::G),
            "b" => Ok(Channel::B),
            "luma" => Ok(Channel::Luma),
            _ => Err(format!("unknown channel {s:?}: expected r, g, b or luma")),
        }
    }
}

/// The parameter family of the extractor (see docs/extraction.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Family {
    /// General photographs of laser lines: [`ExtractParams::photo`].
    #[default]
    Photo,
    /// The probe's own frames: [`ExtractParams::rig`].
    Rig,
}

/// What to extract: everything `None` is chosen from the image itself.
#[derive(Debug, Clone, Default)]
pub struct ExtractOptions {
    /// The channel; `None` = the one where a line stands out most.
    pub channel: Option<Channel>,
    /// Laser line width (FWHM), pixels; `None` = estimated from the image.
    pub line_width_px: Option<f64>,
    /// Region of interest (x, y, width, height), pixels; `None` = the whole image.
    pub roi: Option<[usize; 4]>,
    /// Parameter family.
    pub family: Family,
}

/// One extracted line.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ReportLine {
    /// Centreline points (u, v), full-image pixels, pixel centres at integers, in order.
    pub points: Vec<[f64; 2]>,
    /// Median width (FWHM) along the line, pixels.
    pub width_px: f64,
    /// Mean contrast above the image beside the line, DN.
    pub contrast_dn: f64,
}

/// Times of the workflow, microseconds.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ExtractTiming {
    /// Decoding the file.
    pub decode: f64,
    /// From the decoded image to the lines: channel plane, channel choice and width estimate
    /// (when automatic), extraction.
    pub extract: f64,
    /// Of that: channel plane, channel choice and width estimate.
    pub auto: f64,
    /// Of that: the extractor's clean-up, Steger filter, linking, refinement and bridging.
    pub stages: [f64; 4],
}

/// The result of [`extract_image`].
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ExtractReport {
    /// Layout version ([`EXTRACT_FORMAT_VERSION`]).
    pub format_version: u32,
    /// The image file.
    pub image: String,
    /// Image size (width, height), pixels.
    pub image_size: [usize; 2],
    /// The channel read.
    pub channel: Channel,
    /// Whether the channel was chosen from the image.
    pub channel_auto: bool,
    /// Line width (FWHM) used, pixels.
    pub line_width_px: f64,
    /// Whether the line width was estimated from the image.
    pub line_width_auto: bool,
    /// Parameter family.
    pub family: Family,
    /// Region searched (x, y, width, height).
    pub roi: [usize; 4],
    /// The per-frame work bound was hit: the smallest candidate areas were left out.
    pub work_capped: bool,
    /// The lines found, sorted by their first point.
    pub lines: Vec<ReportLine>,
    /// Times, microseconds.
    pub timing_us: ExtractTiming,
}

/// A decoded image as interleaved RGB8 (grey images have three equal channels).
#[derive(Debug, Clone)]
pub struct LoadedImage {
    /// The pixels.
    pub rgb: RgbImage,
    /// Whether the file held a greyscale image.
    pub grey: bool,
}

/// Reads an image file (PNG, JPEG; 16-bit images are scaled to 8 bits).
pub fn load_image(path: &Path) -> Result<LoadedImage, ExtractAppError> {
    let img = image::open(path).map_err(|source| ExtractAppError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let grey = !img.color().has_color();
    Ok(LoadedImage {
        rgb: img.to_rgb8(),
        grey,
    })
}

/// Reads `path` and extracts its laser lines (see [`extract_loaded`]).
pub fn extract_image(
    path: &Path,
    opts: &ExtractOptions,
) -> Result<(ExtractReport, LoadedImage), ExtractAppError> {
    let t0 = Instant::now();
    let img = load_image(path)?;
    let decode = t0.elapsed().as_secs_f64() * 1e6;
    let mut report = extract_loaded(&img, path, opts)?;
    report.timing_us.decode = decode;
    Ok((report, img))
}

/// Extracts the laser lines of a decoded image; `path` names it in the report and errors.
pub fn extract_loaded(
    img: &LoadedImage,
    path: &Path,
    opts: &ExtractOptions,
) -> Result<ExtractReport, ExtractAppError> {
    let t0 = Instant::now();
    let (w, h) = (img.rgb.width() as usize, img.rgb.height() as usize);
    if let Some(lw) = opts.line_width_px {
        if !(lw.is_finite() && (1.0..=40.0).contains(&lw)) {
            return Err(ExtractAppError::LineWidth(lw));
        }
    }
    let [rx, ry, rw, rh] = opts.roi.unwrap_or([0, 0, w, h]);
    if rw == 0
        || rh == 0
        || rx.checked_add(rw).is_none_or(|e| e > w)
        || ry.checked_add(rh).is_none_or(|e| e > h)
    {
        return Err(ExtractAppError::Roi {
            x: rx,
            y: ry,
            width: rw,
            height: rh,
            image_width: w,
            image_height: h,
            path: path.to_path_buf(),
        });
    }
    let roi = [rx, ry, rw, rh];
    let channel = match opts.channel {
        Some(c) => c,
        None if img.grey => Channel::Luma,
        None => choose_channel(&img.rgb, roi),
    };
    let plane = channel_plane(&img.rgb, channel);
    let line_width_px = match opts.line_width_px {
        Some(lw) => lw,
        None => estimate_line_width(&plane, w, h, roi),
    };
    let auto = t0.elapsed().as_secs_f64() * 1e6;
    let err = |source| ExtractAppError::Extract {
        path: path.to_path_buf(),
        source,
    };
    let view = ImageView::new(&plane, w, h, w).map_err(err)?;
    let region = Region::rect(rx, ry, rw, rh);
    let family = opts.family;
    let run =
        |lw: f64| -> Result<(LineExtractor, Vec<crate::vision::line::Polyline>), ExtractAppError> {
            let params = match family {
                Family::Photo => ExtractParams::photo(lw),
                Family::Rig => ExtractParams::rig(lw),
            };
            let mut ex = LineExtractor::new(params).map_err(err)?;
            let lines = ex.extract(&view, &region, None).map_err(err)?;
            Ok((ex, lines))
        };
    let (ex, lines) = run(line_width_px)?;
    let extract = t0.elapsed().as_secs_f64() * 1e6;
    let lines = lines
        .iter()
        .zip(ex.line_info())
        .map(|(l, i)| ReportLine {
            points: l.points.iter().map(|p| [p.u, p.v]).collect(),
            width_px: i.width_px,
            contrast_dn: i.contrast_dn,
        })
        .collect();
    Ok(ExtractReport {
        format_version: EXTRACT_FORMAT_VERSION,
        image: path.display().to_string(),
        image_size: [w, h],
        channel,
        channel_auto: opts.channel.is_none(),
        line_width_px,
        line_width_auto: opts.line_width_px.is_none(),
        family: opts.family,
        roi,
        work_capped: ex.stats().work_capped,
        lines,
        timing_us: ExtractTiming {
            decode: 0.0,
            extract,
            auto,
            stages: {
                let s = ex.stats();
                [s.cleanup_us, s.filter_us, s.link_us, s.refine_us]
            },
        },
    })
}

/// One channel of an RGB image as a compact 8-bit plane.
pub fn channel_plane(rgb: &RgbImage, c: Channel) -> Vec<u8> {
    let px = rgb.as_raw().chunks_exact(3);
    match c {
        Channel::R => px.map(|p| p[0]).collect(),
        Channel::G => px.map(|p| p[1]).collect(),
        Channel::B => px.map(|p| p[2]).collect(),
        Channel::Luma => px
            .map(|p| {
                ((299 * p[0] as u32 + 587 * p[1] as u32 + 114 * p[2] as u32 + 500) / 1000) as u8
            })
            .collect(),
    }
}

const SURVEY_STEP: usize = 8;
const SURVEY_D: usize = 3;
const SURVEY_PEAKS: u64 = 400;

/// Ridge survey: every `SURVEY_STEP`th row and column of `roi` scanned for pixels above both
/// neighbours `d` px away along the scan (thin lines stand out, plateaus wider than about
/// 2 d - 1 px do not). `at(x, y)` gives the N channel values of a pixel; `f(x, y, contrast,
/// along_row)` is called at every surveyed pixel, the rows first, then the columns (walked row
/// by row, so the image is read in memory order). Generic, so the per-pixel work inlines.
fn survey<const N: usize>(
    at: impl Fn(usize, usize) -> [i32; N],
    roi: [usize; 4],
    d: usize,
    mut f: impl FnMut(usize, usize, [u8; N], bool),
) {
    let [x0, y0, rw, rh] = roi;
    if rw <= 2 * d || rh <= 2 * d {
        return;
    }
    let contrast = |c: [i32; N], a: [i32; N], b: [i32; N]| {
        let mut o = [0u8; N];
        for k in 0..N {
            o[k] = (c[k] - a[k]).min(c[k] - b[k]).clamp(0, 255) as u8;
        }
        o
    };
    for y in (y0..y0 + rh).step_by(SURVEY_STEP) {
        for x in x0 + d..x0 + rw - d {
            f(x, y, contrast(at(x, y), at(x - d, y), at(x + d, y)), true);
        }
    }
    for y in y0 + d..y0 + rh - d {
        for x in (x0..x0 + rw).step_by(SURVEY_STEP) {
            f(x, y, contrast(at(x, y), at(x, y - d), at(x, y + d)), false);
        }
    }
}

/// How much lines stand out in a survey histogram: the mean contrast of the strongest 0.05 %
/// of the surveyed pixels minus that of the 1-5 % band below (texture), DN.
fn survey_score(hist: &[u64; 256]) -> f64 {
    let total: u64 = hist.iter().sum();
    // Mean of the values ranked top_lo .. top_hi (fractions from the top).
    let band = |top_lo: f64, top_hi: f64| -> f64 {
        let (lo, hi) = (
            (total as f64 * top_lo) as u64,
            ((total as f64 * top_hi) as u64).max(1),
        );
        let (mut seen, mut sum, mut n) = (0u64, 0f64, 0u64);
        for v in (0..256).rev() {
            let cnt = hist[v];
            let (a, b) = (seen.max(lo), (seen + cnt).min(hi));
            if b > a {
                sum += v as f64 * (b - a) as f64;
                n += b - a;
            }
            seen += cnt;
            if seen >= hi {
                break;
            }
        }
        if n == 0 {
            0.0
        } else {
            sum / n as f64
        }
    };
    band(0.0, 0.0005) - band(0.01, 0.05)
}

/// The channel of a colour image where a line stands out most (the highest
/// [`survey_score`] of r, g, b and luma), all four surveyed in one pass over the image.
fn choose_channel(rgb: &RgbImage, roi: [usize; 4]) -> Channel {
    let raw = rgb.as_raw();
    let w = rgb.width() as usize;
    let at = |x: usize, y: usize| -> [i32; 4] {
        let i = 3 * (y * w + x);
        let (r, g, b) = (raw[i] as i32, raw[i + 1] as i32, raw[i + 2] as i32);
        [r, g, b, (299 * r + 587 * g + 114 * b + 500) / 1000]
    };
    let mut hist = [[0u64; 256]; 4];
    survey(at, roi, SURVEY_D, |_, _, v, _| {
        for k in 0..4 {
            hist[k][v[k] as usize] += 1;
        }
    });
    let mut best = (f64::NEG_INFINITY, Channel::Luma);
    for (k, c) in [Channel::R, Channel::G, Channel::B, Channel::Luma]
        .into_iter()
        .enumerate()
    {
        let s = survey_score(&hist[k]);
        if s > best.0 {
            best = (s, c);
        }
    }
    best.1
}

/// The strongest ridge peaks (x, y, found along a row) of a plane's survey at scale `d`:
/// about `SURVEY_PEAKS` of them (contrast at least 4 DN), at most 4 times that.
fn survey_peaks(p: &[u8], w: usize, roi: [usize; 4], d: usize) -> Vec<(usize, usize, bool)> {
    let at = |x: usize, y: usize| [p[y * w + x] as i32];
    let mut hist = [0u64; 256];
    survey(at, roi, d, |_, _, v, _| hist[v[0] as usize] += 1);
    // The contrast above which about SURVEY_PEAKS pixels lie (at least 4 DN).
    let mut seen = 0;
    let mut thr = 255u8;
    for v in (4..256).rev() {
        seen += hist[v];
        thr = v as u8;
        if seen >= SURVEY_PEAKS {
            break;
        }
    }
    let mut out = Vec::new();
    survey(at, roi, d, |x, y, v, row| {
        if v[0] >= thr && out.len() < 4 * SURVEY_PEAKS as usize {
            out.push((x, y, row));
        }
    });
    out
}

/// Full width at half maximum of the profile through (x, y) along a row (`along_row`) or a
/// column: from the profile's maximum, half way down to the higher of the two side minima
/// (within 16 px), linearly interpolated; with the maximum (DN).
fn fwhm_at(
    p: &[u8],
    w: usize,
    h: usize,
    x: usize,
    y: usize,
    along_row: bool,
) -> Option<(f64, f64)> {
    let n = if along_row { w } else { h };
    let k0 = if along_row { x } else { y };
    let at = |k: usize| -> f64 {
        if along_row {
            p[y * w + k] as f64
        } else {
            p[k * w + x] as f64
        }
    };
    // Up to the profile's maximum first (the survey's pixel may sit on a flank).
    let mut k0 = k0;
    for _ in 0..24 {
        let up = [k0.checked_sub(1), (k0 + 1 < n).then_some(k0 + 1)]
            .into_iter()
            .flatten()
            .max_by(|a, b| at(*a).total_cmp(&at(*b)));
        match up {
            Some(k) if at(k) > at(k0) => k0 = k,
            _ => break,
        }
    }
    let c = at(k0);
    // Background each side: the lowest value within 16 px; the higher of the two.
    let side_min = |dir: isize| -> f64 {
        (1..=16isize)
            .map(|t| k0 as isize + dir * t)
            .filter(|&k| k >= 0 && (k as usize) < n)
            .map(|k| at(k as usize))
            .fold(c, f64::min)
    };
    let (bl, br) = (side_min(-1), side_min(1));
    let bg = bl.max(br);
    if c - bg < 4.0 {
        return None;
    }
    let half = 0.5 * (c + bg);
    let cross = |dir: isize| -> Option<f64> {
        let mut k = k0 as isize;
        let mut prev = c;
        for step in 1..=24 {
            let nk = k + dir;
            if nk < 0 || nk as usize >= n {
                return None;
            }
            let v = at(nk as usize);
            if v <= half {
                let frac = (prev - half) / (prev - v).max(1e-9);
                return Some(step as f64 - 1.0 + frac);
            }
            prev = v;
            k = nk;
        }
        None
    };
    Some((cross(-1)? + cross(1)?, c))
}

/// Median half-maximum width (pixels) at the given survey peaks, along the scan that found
/// each (or across it if narrower but consistent: a line crossing the scan obliquely is wider
/// along it), and the fraction of them whose maximum is clipped (>= 250 DN); `None` if fewer
/// than 5 are measurable.
fn median_fwhm(p: &[u8], w: usize, h: usize, peaks: &[(usize, usize, bool)]) -> Option<(f64, f64)> {
    let mut clipped = 0usize;
    let mut widths: Vec<f64> = peaks
        .iter()
        .filter_map(|&(x, y, row)| {
            let (a, c) = fwhm_at(p, w, h, x, y, row)?;
            clipped += (c >= 250.0) as usize;
            match fwhm_at(p, w, h, x, y, !row) {
                Some((b, _)) if b < a && b >= 0.7 * a => Some(b),
                _ => Some(a),
            }
        })
        .collect();
    if widths.len() < 5 {
        return None;
    }
    let n = widths.len();
    let m = n / 2;
    let med = *widths.select_nth_unstable_by(m, |a, b| a.total_cmp(b)).1;
    Some((med, clipped as f64 / n as f64))
}

/// Line width (FWHM, pixels) estimated from the image plane `p` (w x h): the median
/// half-maximum width at the strongest ridge peaks of a survey at 3 px. A survey at 3 px
/// cannot see a plateau wider than ~5 px, so when the line clips (a quarter or more of those
/// peaks at >= 250 DN: a saturated stripe is a plateau) the survey is repeated at the ridge
/// scale the width calls for (the photo family's `ridge_px`, ceil(0.75 w) + 1) while that
/// finds consistently wider ridges (by 25 % or more; at most 3 times). Within 1.5-20 px,
/// 3 px if no peak is measurable.
fn estimate_line_width(p: &[u8], w: usize, h: usize, roi: [usize; 4]) -> f64 {
    let Some((mut est, clipped)) = median_fwhm(p, w, h, &survey_peaks(p, w, roi, SURVEY_D)) else {
        return 3.0;
    };
    if clipped >= 0.25 {
        let mut d = SURVEY_D;
        for _ in 0..3 {
            let nd = (0.75 * est.clamp(1.5, 20.0)).ceil() as usize + 1;
            if nd <= d {
                break;
            }
            d = nd;
            match median_fwhm(p, w, h, &survey_peaks(p, w, roi, d)) {
                Some((next, _)) if next >= 1.25 * est => est = next,
                _ => break,
            }
        }
    }
    est.clamp(1.5, 20.0)
}

/// Draws the report's lines over a dimmed copy of the image (each line its colour, its start
/// marked) and writes it as PNG; an existing file is replaced only with `force`.
pub fn write_overlay(
    img: &LoadedImage,
    report: &ExtractReport,
    out: &Path,
    force: bool,
) -> Result<(), ExtractAppError> {
    if out.exists() && !force {
        return Err(ExtractAppError::OverlayExists(out.to_path_buf()));
    }
    let rgb = &img.rgb;
    let mut o = RgbImage::from_fn(rgb.width(), rgb.height(), |x, y| {
        let p = rgb.get_pixel(x, y);
        Rgb([p[0] / 2, p[1] / 2, p[2] / 2])
    });
    let colours = [
        [0, 255, 0],
        [0, 200, 255],
        [255, 255, 0],
        [255, 0, 255],
        [0, 255, 160],
    ];
    let put = |o: &mut RgbImage, x: f64, y: f64, c: [u8; 3]| {
        let (x, y) = (x.round(), y.round());
        if x >= 0.0 && y >= 0.0 && (x as u32) < o.width() && (y as u32) < o.height() {
            o.put_pixel(x as u32, y as u32, Rgb(c));
        }
    };
    for (k, l) in report.lines.iter().enumerate() {
        let c = colours[k % colours.len()];
        for w in l.points.windows(2) {
            let (a, b) = (w[0], w[1]);
            let steps = ((b[0] - a[0]).abs().max((b[1] - a[1]).abs()).ceil() as usize).max(1);
            for s in 0..=steps {
                let f = s as f64 / steps as f64;
                put(
                    &mut o,
                    a[0] + f * (b[0] - a[0]),
                    a[1] + f * (b[1] - a[1]),
                    c,
                );
            }
        }
        if let Some(p) = l.points.first() {
            for d in -2..=2 {
                put(&mut o, p[0] + d as f64, p[1], [255, 60, 60]);
                put(&mut o, p[0], p[1] + d as f64, [255, 60, 60]);
            }
        }
    }
    let mut bytes = Vec::new();
    o.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .map_err(|e| ExtractAppError::OverlayWrite {
        path: out.to_path_buf(),
        reason: e.to_string(),
    })?;
    crate::base::write_atomic(out, &bytes).map_err(|e| ExtractAppError::OverlayWrite {
        path: out.to_path_buf(),
        reason: e.to_string(),
    })
}
