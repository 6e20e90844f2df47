//! The frame combination: sections into a frame's parameters and frames into a capture's,
//! weighted by their uncertainties (random effects), with the capture's outlier frames
//! rejected and named.

use super::form::ThreadNominal;
use super::section::{lead_error_per_inch, SectionParams};
use super::verdict::Verdict;
use crate::base::stats::{median, median_and_mad_sigma};

/// Combined parameters of one frame (or a capture): means over the sections weighted by their
/// fit uncertainty, with the standard uncertainty of each.
#[derive(Debug, Clone, PartialEq)]
pub struct ThreadParams {
    /// Pitch, mm.
    pub pitch_mm: f64,
    /// Lead error per inch, mm.
    pub lead_error_per_inch_mm: f64,
    /// Teeth used.
    pub teeth: usize,
    /// Thread height, mm.
    pub thread_height_mm: f64,
    /// Taper on diameter, mm/m.
    pub taper_mm_per_m: f64,
    /// Standard uncertainty of the pitch, mm.
    pub u_pitch_mm: f64,
    /// Standard uncertainty of the thread height, mm.
    pub u_thread_height_mm: f64,
    /// Standard uncertainty of the taper, mm/m.
    pub u_taper_mm_per_m: f64,
    /// Pass/fail with margins.
    pub verdict: Verdict,
}

/// Combination of estimates (x_i, u_i) of one quantity by the random-effects model
/// (DerSimonian-Laird): where the estimates scatter more than their uncertainties allow
/// (chi-square above its degrees of freedom), a common between-estimate variance tau^2 is
/// estimated from that excess and added to every u_i^2; the weighted mean uses
/// w_i = 1/(u_i^2 + tau^2) and its standard uncertainty is sqrt(1/sum w_i). With consistent
/// estimates this is the inverse-variance mean; with scatter that the fits do not explain
/// (per-frame systematic errors) the weights even out towards the plain mean.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Combined {
    /// Weighted mean.
    pub value: f64,
    /// Standard uncertainty of the mean.
    pub u: f64,
    /// Sample standard deviation of the estimates (0 for one).
    pub spread: f64,
    /// Between-estimate standard deviation tau added to each u_i.
    pub tau: f64,
}

/// Combines estimates `(value, standard uncertainty)` (see [`Combined`]); None when empty.
/// Uncertainties below `u_floor`, or below the median of the estimates' uncertainties, are
/// raised to it: no estimate weighs more than a typical one, since a small u from a wall fit
/// did not come with a small error on the twin (docs/measurement.md), while a large u (a short
/// or sparse wall) still lowers its estimate's weight.
pub fn combine_weighted(est: &[(f64, f64)], u_floor: f64) -> Option<Combined> {
    combine_iter(est.iter().copied(), u_floor)
}

/// Most estimates whose uncertainties [`combine_iter`] takes the median of on the stack.
const STACK_ESTIMATES: usize = 32;

/// Median of the estimates' uncertainties (in a stack buffer for up to [`STACK_ESTIMATES`]).
fn median_u(est: impl Iterator<Item = (f64, f64)> + Clone) -> f64 {
    let n = est.clone().count();
    let mut stack = [0.0; STACK_ESTIMATES];
    let mut heap = Vec::new();
    let buf: &mut [f64] = if n <= STACK_ESTIMATES {
        &mut stack[..n]
    } else {
        heap.resize(n, 0.0);
        &mut heap
    };
    for (b, e) in buf.iter_mut().zip(est) {
        *b = e.1;
    }
    median(buf).unwrap_or(0.0)
}

/// [`combine_weighted`] over an iterator (allocates nothing for up to [`STACK_ESTIMATES`]
/// estimates).
fn combine_iter(est: impl Iterator<Item = (f64, f64)> + Clone, u_floor: f64) -> Option<Combined> {
    let count = est.clone().count();
    if count == 0 {
        return None;
    }
    let u_floor = u_floor.max(median_u(est.clone()));
    let var = |u: f64| u.max(u_floor).max(1e-15).powi(2);
    let wmean = |tau2: f64| {
        let sw: f64 = est.clone().map(|e| 1.0 / (var(e.1) + tau2)).sum();
        let m = est.clone().map(|e| e.0 / (var(e.1) + tau2)).sum::<f64>() / sw;
        (m, sw)
    };
    let n = count as f64;
    let (m0, sw) = wmean(0.0);
    let (spread, tau2) = if count > 1 {
        let m = est.clone().map(|e| e.0).sum::<f64>() / n;
        let sd = (est.clone().map(|e| (e.0 - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        let q = est
            .clone()
            .map(|e| (e.0 - m0).powi(2) / var(e.1))
            .sum::<f64>();
        let sw2: f64 = est.clone().map(|e| 1.0 / var(e.1).powi(2)).sum();
        let tau2 = ((q - (n - 1.0)) / (sw - sw2 / sw)).max(0.0);
        (sd, tau2)
    } else {
        (0.0, 0.0)
    };
    let (mean, sw) = wmean(tau2);
    Some(Combined {
        value: mean,
        u: (1.0 / sw).sqrt(),
        spread,
        tau: tau2.sqrt(),
    })
}

/// Floors of the standard uncertainties used as weights (pitch mm, height mm, taper mm/m): a
/// fit's uncertainty can still come out below what a wall really gives (a short wall, few
/// residual lags); [`combine_weighted`] also floors each u at the median u.
pub const U_FLOOR: (f64, f64, f64) = (0.0005, 0.0005, 0.05);

/// Combines section results into the frame's parameters (weighted by their uncertainties).
pub fn combine_sections(
    sections: &[&SectionParams],
    nominal: &ThreadNominal,
) -> Option<ThreadParams> {
    let pick = |f: fn(&SectionParams) -> (f64, f64), floor: f64| {
        combine_iter(sections.iter().map(move |s| f(s)), floor)
    };
    // Sections whose walls did not determine the pitch (infinite u) are left out of it.
    let pitch = combine_iter(
        sections
            .iter()
            .map(|s| (s.pitch_mm, s.u_pitch_mm))
            .filter(|e| e.1.is_finite()),
        U_FLOOR.0,
    )?;
    let height = pick(|s| (s.thread_height_mm, s.u_thread_height_mm), U_FLOOR.1)?;
    let taper = pick(|s| (s.taper_mm_per_m, s.u_taper_mm_per_m), U_FLOOR.2)?;
    let teeth = sections.iter().map(|s| s.teeth).sum();
    Some(ThreadParams {
        pitch_mm: pitch.value,
        lead_error_per_inch_mm: lead_error_per_inch(pitch.value, nominal.form.pitch_mm),
        teeth,
        thread_height_mm: height.value,
        taper_mm_per_m: taper.value,
        u_pitch_mm: pitch.u,
        u_thread_height_mm: height.u,
        u_taper_mm_per_m: taper.u,
        verdict: Verdict::judge(nominal, pitch.value, height.value, taper.value),
    })
}

/// A frame left out of a capture's combination, and why.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RejectedFrame {
    /// Index of the frame in the capture's results.
    pub index: usize,
    /// Why, in words (which parameter, how far from the others).
    pub reason: String,
}

/// A capture's combined parameters (see [`combine_frames`]).
#[derive(Debug, Clone, PartialEq)]
pub struct CaptureParams {
    /// Frames in the capture.
    pub frames: usize,
    /// Frames with a measurement.
    pub measured: usize,
    /// Frames combined (measured and not rejected).
    pub used: usize,
    /// Pitch, mm.
    pub pitch: Combined,
    /// Thread height, mm.
    pub thread_height: Combined,
    /// Taper on diameter, mm/m.
    pub taper: Combined,
    /// Teeth used over the combined frames.
    pub teeth: usize,
    /// Frames rejected as outliers.
    pub rejected: Vec<RejectedFrame>,
    /// Verdict on the combined values.
    pub verdict: Verdict,
}

/// Outlier limit of [`combine_frames`], in robust standard deviations from the median.
pub const FRAME_OUTLIER_SIGMAS: f64 = 4.0;

/// Combines the frames of a capture (each frame already combines its sections): with at least
/// five measured frames, a frame whose
/// pitch, height or taper lies more than [`FRAME_OUTLIER_SIGMAS`] robust SDs (1.4826 MAD, at
/// least the frame's own uncertainty) from the median of the frames is rejected with the
/// reason; the rest are combined per parameter by [`combine_weighted`].
pub fn combine_frames(
    results: &[Option<ThreadParams>],
    nominal: &ThreadNominal,
) -> Option<CaptureParams> {
    let ok: Vec<(usize, &ThreadParams)> = results
        .iter()
        .enumerate()
        .filter_map(|(i, r)| r.as_ref().map(|p| (i, p)))
        .collect();
    if ok.is_empty() {
        return None;
    }
    type Get = fn(&ThreadParams) -> (f64, f64);
    let elements: [(&str, &str, Get, f64); 3] = [
        ("pitch", "mm", |p| (p.pitch_mm, p.u_pitch_mm), U_FLOOR.0),
        (
            "thread height",
            "mm",
            |p| (p.thread_height_mm, p.u_thread_height_mm),
            U_FLOOR.1,
        ),
        (
            "taper",
            "mm/m",
            |p| (p.taper_mm_per_m, p.u_taper_mm_per_m),
            U_FLOOR.2,
        ),
    ];
    let mut rejected: Vec<RejectedFrame> = Vec::new();
    if ok.len() >= 5 {
        for (name, unit, get, floor) in elements {
            let mut v: Vec<f64> = ok.iter().map(|(_, p)| get(p).0).collect();
            let (med, mad) = median_and_mad_sigma(&mut v).unwrap_or((0.0, 0.0));
            for (i, p) in &ok {
                let (x, u) = get(p);
                let s = mad.max(u).max(floor);
                let k = (x - med).abs() / s;
                if k > FRAME_OUTLIER_SIGMAS && !rejected.iter().any(|r| r.index == *i) {
                    rejected.push(RejectedFrame {
                        index: *i,
                        reason: format!(
                            "{name} {x:.4} {unit} is {k:.1} robust SD ({s:.4} {unit}) from the median {med:.4} {unit} of {} frames",
                            ok.len()
                        ),
                    });
                }
            }
        }
    }
    let kept: Vec<&ThreadParams> = ok
        .iter()
        .filter(|(i, _)| !rejected.iter().any(|r| r.index == *i))
        .map(|(_, p)| *p)
        .collect();
    let comb = |get: Get, floor: f64| {
        combine_weighted(&kept.iter().map(|p| get(p)).collect::<Vec<_>>(), floor)
    };
    let pitch = comb(elements[0].2, U_FLOOR.0)?;
    let height = comb(elements[1].2, U_FLOOR.1)?;
    let taper = comb(elements[2].2, U_FLOOR.2)?;
    rejected.sort_by_key(|r| r.index);
    Some(CaptureParams {
        frames: results.len(),
        measured: ok.len(),
        used: kept.len(),
        teeth: kept.iter().map(|p| p.teeth).sum(),
        verdict: Verdict::judge(nominal, pitch.value, height.value, taper.value),
        pitch,
        thread_height: height,
        taper,
        rejected,
    })
}
