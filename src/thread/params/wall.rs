//! The wall fit: the nominal tooth form fitted to every point of one wall (crest and root
//! envelopes, pitch line, pitch, truncations) by the crate's Levenberg-Marquardt solver, with
//! outlier and junction rejection, the parameters' covariance and the per-tooth positions; all
//! buffers in a caller-owned [`WallScratch`].

use super::form::{
    Kind, Params, Shape, ToothForm, N_PARAMS, P_CENTRE, P_FORM_A, P_FORM_B, P_PHASE, P_PITCH,
    P_SLOPE,
};
use super::ParamError;
use crate::base::lm::{self, Problem};
use crate::base::stats::{median, MAD_TO_SIGMA};
use nalgebra::{DMatrix, DVector, Matrix6, Vector6};

/// Most teeth a wall fit reports positions for (64 teeth are 160 mm of 10-round thread, far
/// more than a prism face sees); further teeth still count in the fit, not in the list.
pub const MAX_WALL_TEETH: usize = 64;

/// Most per-tooth pitches a section reports (both walls).
pub const MAX_SECTION_TEETH: usize = 2 * MAX_WALL_TEETH;

/// A list of at most `N` values held inline (no heap), read as a slice.
#[derive(Clone, Copy, PartialEq)]
pub struct ToothValues<const N: usize> {
    len: usize,
    v: [f64; N],
}

/// Per-tooth values of one wall.
pub type WallTeeth = ToothValues<MAX_WALL_TEETH>;

/// Per-tooth values of one section.
pub type SectionTeeth = ToothValues<MAX_SECTION_TEETH>;

impl<const N: usize> Default for ToothValues<N> {
    fn default() -> Self {
        Self {
            len: 0,
            v: [0.0; N],
        }
    }
}

impl<const N: usize> ToothValues<N> {
    /// Appends `x`; false (and nothing stored) when the list is full.
    pub fn push(&mut self, x: f64) -> bool {
        if self.len == N {
            return false;
        }
        self.v[self.len] = x;
        self.len += 1;
        true
    }

    /// The values as a slice.
    pub fn as_slice(&self) -> &[f64] {
        &self.v[..self.len]
    }

    /// The values as a mutable slice.
    pub fn as_mut_slice(&mut self) -> &mut [f64] {
        &mut self.v[..self.len]
    }
}

impl<const N: usize> std::ops::Deref for ToothValues<N> {
    type Target = [f64];
    fn deref(&self) -> &[f64] {
        self.as_slice()
    }
}

impl<const N: usize> std::ops::DerefMut for ToothValues<N> {
    fn deref_mut(&mut self) -> &mut [f64] {
        self.as_mut_slice()
    }
}

impl<const N: usize> std::fmt::Debug for ToothValues<N> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_list().entries(self.as_slice()).finish()
    }
}

impl<const N: usize> serde::Serialize for ToothValues<N> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.as_slice().serialize(s)
    }
}

impl<const N: usize> Extend<f64> for ToothValues<N> {
    fn extend<I: IntoIterator<Item = f64>>(&mut self, iter: I) {
        for x in iter {
            if !self.push(x) {
                break;
            }
        }
    }
}

/// Reusable buffers of [`fit_wall`]: after the first wall of a size, walls up to that size
/// allocate nothing.
#[derive(Debug, Default, Clone)]
pub struct WallScratch {
    pts: Vec<[f64; 2]>,
    keep: Vec<bool>,
    keep_all: Vec<bool>,
    res: Vec<f64>,
    teeth: Vec<i64>,
    zr: Vec<(f64, f64)>,
    lm: lm::Workspace,
    /// Junction zone of round forms, mm (None = [`JUNCTION_EXCLUSION_MM`]).
    junction_mm: Option<f64>,
    /// Gaussian 1-sigma the image blur smooths the profile with along the line, mm on the
    /// wall (None = no correction of the crest and root levels).
    smoothing_mm: Option<f64>,
}

impl WallScratch {
    /// Sets the junction zone of round-form fits, mm (`None` = [`JUNCTION_EXCLUSION_MM`]);
    /// values are held to 0.05-0.30 mm.
    pub fn set_junction_exclusion_mm(&mut self, mm: Option<f64>) {
        self.junction_mm = mm.filter(|x| x.is_finite()).map(|x| x.clamp(0.05, 0.30));
    }

    /// Sets the blur the crest and root levels of round forms are corrected for (see
    /// [`line_smoothing_sigma_mm`]), mm on the wall; `None` = no correction.
    pub fn set_line_smoothing_mm(&mut self, sigma_mm: Option<f64>) {
        self.smoothing_mm = sigma_mm
            .filter(|x| x.is_finite() && *x > 0.0)
            .map(|x| x.min(0.5));
    }

    /// Sizes the buffers for walls of up to `points` points (so that even the first fit of such
    /// a wall allocates nothing in them).
    pub fn reserve(&mut self, points: usize) {
        self.pts.reserve(points);
        self.keep.reserve(points);
        self.keep_all.reserve(points);
        self.res.reserve(points);
        self.teeth.reserve(points);
        self.zr.reserve(points);
        self.lm.reserve(points, N_PARAMS);
    }
}

/// Fitted tooth form of one wall (one lit profile), in wall coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct WallFit {
    /// Axial origin the fit is expressed about (mean z of the points), mm.
    pub z_ref_mm: f64,
    /// Sharp-V centre line radius at `z_ref_mm`, mm (the line halfway between the V apexes).
    pub centre_radius_mm: f64,
    /// Slope dr/dz of the wall's cone generator (half the taper on diameter), mm/mm.
    pub slope: f64,
    /// Axial position of a crest (sharp-V apex) nearest `z_ref_mm`, mm.
    pub crest_z_mm: f64,
    /// Fitted pitch (axial spacing of the teeth), mm.
    pub pitch_mm: f64,
    /// Fitted crest truncation, mm.
    pub crest_truncation_mm: f64,
    /// Fitted root truncation, mm.
    pub root_truncation_mm: f64,
    /// Thread height, crest envelope to root envelope perpendicular to the axis, mm.
    pub thread_height_mm: f64,
    /// Crest envelope radius at `z_ref_mm` (same slope), mm.
    pub crest_envelope_mm: f64,
    /// Root envelope radius at `z_ref_mm` (same slope), mm.
    pub root_envelope_mm: f64,
    /// Axial positions of the individual teeth found (crest apexes), mm, ascending (at most
    /// [`MAX_WALL_TEETH`]).
    pub tooth_z_mm: WallTeeth,
    /// Thread height of each tooth of `tooth_z_mm` (its root zone's mean residual less its crest
    /// zone's, added to the fitted height), mm; NaN where a zone has too few points.
    pub tooth_height_mm: WallTeeth,
    /// Mean residual of each tooth's crest zone (of `tooth_z_mm`), mm: positive where the crest
    /// lies farther from the axis than the fitted form (a truncated or vanishing crest).
    pub tooth_crest_offset_mm: WallTeeth,
    /// Axial position of the worst quarter of every tooth period the wall covers (kept points
    /// or not), mm, ascending.
    pub deviation_z_mm: WallTeeth,
    /// Largest departure of each tooth of `deviation_z_mm` from the fitted form (signed mean
    /// residual of the worst two adjacent eighths of its period; negative = wall nearer the
    /// axis), mm.
    pub deviation_mm: WallTeeth,
    /// RMS residual of the fit, micrometres.
    pub rms_um: f64,
    /// Points used after outlier rejection.
    pub points_used: usize,
    /// Axial extent of the points, mm.
    pub length_mm: f64,
    /// Standard uncertainty of the pitch from the fit (residual scatter, inflated for the
    /// residuals' correlation along the wall), mm.
    pub u_pitch_mm: f64,
    /// Standard uncertainty of the slope from the fit (as `u_pitch_mm`), mm/mm.
    pub u_slope: f64,
    /// Standard uncertainty of the thread height from the fit, mm.
    pub u_height_mm: f64,
    /// Kept points on the buttress load flank (0 for round forms).
    pub load_flank_points: usize,
    /// Buttress teeth with kept stab-flank points (0 for round forms).
    pub stab_flanks: usize,
    /// False when the wall does not determine the pitch (a buttress wall with one stab flank
    /// and no load flank): `pitch_mm` is then the nominal pitch, held, and `u_pitch_mm` is
    /// infinite; the section takes its pitch from the other wall.
    pub pitch_fitted: bool,
    /// False when the buttress crest flat width was held (fewer than
    /// [`MIN_LOAD_FLANK_POINTS`] load-flank points): it is then not a measurement.
    pub crest_flat_fitted: bool,
}

impl WallFit {
    /// Pitch between consecutive teeth, mm.
    pub fn per_tooth_pitch_mm(&self) -> impl Iterator<Item = f64> + '_ {
        self.tooth_z_mm.windows(2).map(|w| w[1] - w[0])
    }

    /// Radius of the pitch line (midway between crest and root envelopes) at z, mm.
    pub fn pitch_line_mm(&self, z_mm: f64) -> f64 {
        0.5 * (self.crest_envelope_mm + self.root_envelope_mm) + self.slope * (z_mm - self.z_ref_mm)
    }
}

/// Half-width of the axial zone left out of the fit around each arc-flank junction, mm.
/// Measured on the twin (noise-free reference frame, api-10rd): the height bias is -6.1 um with
/// all points, -2.2 um at 0.10 mm, -0.9 um at 0.15 mm, -0.5 um at 0.20 mm; 0.15 mm keeps about
/// half the points.
pub const JUNCTION_EXCLUSION_MM: f64 = 0.15;

/// Line width on the wall (the extractor's median width estimate times wall mm per pixel) of
/// the twin frames [`JUNCTION_EXCLUSION_MM`] was measured on (speckle grain 1.5 px, uniform
/// blur 0.5 px: 2.33 px, 0.102 mm on the reference rig).
pub const JUNCTION_REFERENCE_WIDTH_MM: f64 = 0.102;

/// Gaussian 1-sigma of the blur in a line image of measured FWHM `width_mm` on the wall whose
/// sheet alone is `sheet_fwhm_mm` wide: Gaussian widths add in squares, FWHM = 2.355 sigma;
/// the blur smooths the profile along the line by the same sigma as it widens it across.
/// On the twin (reference rig, api-10rd, noise-free, blur 0.5 / 0.8 / 1.2 px: widths 2.33 /
/// 2.78 / 3.48 px) the uncorrected height bias is -0.9 / -3.0 / -6.7 um, and
/// (1/r_crest + 1/r_root) s^2 / 2 from this sigma is 1.2 / 3.2 / 7.1 um.
pub fn line_smoothing_sigma_mm(width_mm: f64, sheet_fwhm_mm: f64) -> f64 {
    let d = width_mm * width_mm - sheet_fwhm_mm * sheet_fwhm_mm;
    if d.is_finite() && d > 0.0 {
        (d / (8.0 * std::f64::consts::LN_2)).sqrt()
    } else {
        0.0
    }
}

/// Junction zone for a line of measured width `width_mm` on the wall: the extractor rounds
/// the curvature step at a junction over a length proportional to the width of the line's
/// image (its smoothing follows the width), so the zone scales with it from the reference
/// ([`JUNCTION_EXCLUSION_MM`] at [`JUNCTION_REFERENCE_WIDTH_MM`]), held to 0.05-0.30 mm.
pub fn junction_exclusion_for_width(width_mm: f64) -> f64 {
    if !(width_mm.is_finite() && width_mm > 0.0) {
        return JUNCTION_EXCLUSION_MM;
    }
    (JUNCTION_EXCLUSION_MM * width_mm / JUNCTION_REFERENCE_WIDTH_MM).clamp(0.05, 0.30)
}

/// Half-width of the zone left out around each corner of the buttress section, mm (its
/// corners are sharp; the extractor rounds them). Twin, 3 buttress frames (seeds 61-63): mean
/// |error| pitch 2.4/1.6/2.8/2.4 um, height 2.1/1.4/1.3/1.5 um at 0/0.03/0.06/0.10 mm; the
/// load flank is only 0.08 mm wide, so a wider zone removes it and the phase weakens.
pub const BUTTRESS_CORNER_EXCLUSION_MM: f64 = 0.03;

/// Fewest kept load-flank points for the buttress crest flat width (`P_FORM_B`) to be fitted. The
/// width shows only in where the load flank sits against the stab flank: without the load
/// flank (hidden from one view on the reference rig, docs/measurement.md) the phase z0 and the
/// width move the stab flanks the same way (J^T J singular along dz0 = dcw/2), so the width is
/// held at the first round's value and left out of the covariance; the pitch and the height
/// do not depend on it.
pub const MIN_LOAD_FLANK_POINTS: usize = 3;

/// All six parameters fitted.
const ALL_FREE: [bool; N_PARAMS] = [true; N_PARAMS];

#[inline]
fn model(shape: &Shape, th: &Params, z: f64) -> f64 {
    th[P_CENTRE]
        + th[P_SLOPE] * z
        + shape.value(z - th[P_PHASE], th[P_PITCH], th[P_FORM_A], th[P_FORM_B])
}

/// Weighted residual of one point (normal distance for buttress, radial for round).
#[inline]
fn residual(shape: &Shape, th: &Params, p: &[f64; 2]) -> f64 {
    match shape.kind {
        Kind::Round => p[1] - model(shape, th, p[0]),
        Kind::Buttress { .. } => {
            let g = shape.value_grad(p[0] - th[P_PHASE], th[P_PITCH], th[P_FORM_A], th[P_FORM_B]);
            (p[1] - th[P_CENTRE] - th[P_SLOPE] * p[0] - g[0]) * shape.weight(g[1]).sqrt()
        }
    }
}

/// Coarse phase: the crest offset z0 over one pitch (and for buttress, which way the load flank
/// faces) minimising the variance of the residual, m taken as the mean residual.
fn phase_search(
    shape: &Shape,
    pts: &[[f64; 2]],
    b0: f64,
    q: (f64, f64),
    p0: f64,
) -> (Shape, f64, f64) {
    let candidates: &[Shape] = match shape.kind {
        Kind::Round => &[*shape],
        Kind::Buttress { .. } => &[*shape, shape.mirrored()],
    };
    // A coarse search: about 300 points of the wall suffice (the fit refines the phase).
    let stride = (pts.len() / 300).max(1);
    let nf = pts.iter().step_by(stride).count() as f64;
    let steps = match shape.kind {
        Kind::Round => 32,
        Kind::Buttress { .. } => 64,
    };
    let mut best = (f64::INFINITY, *shape, 0.0, 0.0);
    for sh in candidates {
        for k in 0..steps {
            let z0 = p0 * k as f64 / steps as f64;
            let mut s = 0.0;
            let mut s2 = 0.0;
            for p in pts.iter().step_by(stride) {
                let d = p[1] - b0 * p[0] - sh.value(p[0] - z0, p0, q.0, q.1);
                s += d;
                s2 += d * d;
            }
            let var = s2 / nf - (s / nf).powi(2);
            if var < best.0 {
                best = (var, *sh, z0, s / nf);
            }
        }
    }
    (best.1, best.2, best.3)
}

/// The tooth-form fit as a least-squares problem over the kept points: residuals radial
/// (round) or normal to the profile (buttress); J^T J and J^T r accumulated per point from the
/// form's analytic derivatives; the form parameters clamped physical after each step.
struct ToothFit<'a> {
    shape: &'a Shape,
    pts: &'a [[f64; 2]],
    keep: &'a [bool],
}

impl ToothFit<'_> {
    fn kept(&self) -> impl Iterator<Item = &[f64; 2]> {
        self.pts
            .iter()
            .zip(self.keep)
            .filter(|(_, &k)| k)
            .map(|(p, _)| p)
    }
}

impl Problem for ToothFit<'_> {
    fn n_params(&self) -> usize {
        N_PARAMS
    }

    fn residuals(&self, p: &[f64], out: &mut Vec<f64>) {
        let th = Params::from_column_slice(p);
        out.extend(self.kept().map(|q| residual(self.shape, &th, q)));
    }

    fn normal_equations(&self, p: &[f64], jtj: &mut DMatrix<f64>, jtr: &mut DVector<f64>) -> bool {
        let th = Params::from_column_slice(p);
        let shape = self.shape;
        let mut a = Matrix6::<f64>::zeros();
        let mut b = Vector6::<f64>::zeros();
        for q in self.kept() {
            let g = shape.value_grad(q[0] - th[P_PHASE], th[P_PITCH], th[P_FORM_A], th[P_FORM_B]);
            let sw = shape.weight(g[1]).sqrt();
            let f0 = th[P_CENTRE] + th[P_SLOPE] * q[0] + g[0];
            // d(model)/d(params); the residual (r - model) has the opposite sign.
            let j = Vector6::new(1.0, q[0], -g[1], g[2], g[3], g[4]) * sw;
            let r = (q[1] - f0) * sw;
            a += j * j.transpose();
            b += j * r;
        }
        jtj.copy_from(&a);
        jtr.copy_from(&(-b));
        true
    }

    fn project(&self, p: &mut [f64]) {
        let mut th = Params::from_column_slice(p);
        self.shape.clamp(&mut th);
        p.copy_from_slice(th.as_slice());
    }
}

/// Damping schedule of the tooth-form fit: at most 25 steps of 8 tries, lambda x0.3 after a
/// step, stop below a relative cost change of 1e-9 or a step of 1e-9.
const TOOTH_FIT_LM: lm::Options = lm::Options {
    max_iterations: 25,
    max_tries: 8,
    cost_tolerance: 1e-9,
    step_tolerance: 1e-9,
    initial_lambda: 1e-3,
    lambda_down: 0.3,
    lambda_up: 10.0,
    min_lambda: 1e-9,
    diagonal_floor: 1e-9,
    accept_equal_cost: true,
};

/// Fits the form over the kept points with the parameters whose `free` entry is false held;
/// returns the parameters and the normal matrix J^T J at the solution (zero rows and columns
/// for the held parameters). Fails when the pitch left the plausible band.
fn tooth_fit(
    shape: &Shape,
    pts: &[[f64; 2]],
    keep: &[bool],
    th: Params,
    form: &ToothForm,
    free: &[bool; N_PARAMS],
    ws: &mut lm::Workspace,
) -> Result<(Params, Matrix6<f64>), ParamError> {
    let problem = ToothFit { shape, pts, keep };
    let mut p = [0.0; N_PARAMS];
    p.copy_from_slice(th.as_slice());
    ws.solve_masked(&problem, &mut p, free, &TOOTH_FIT_LM);
    let th = Params::from_column_slice(&p);
    if !th.iter().all(|v| v.is_finite()) || (th[P_PITCH] / form.pitch_mm - 1.0).abs() > 0.2 {
        return Err(ParamError::FitFailed {
            reason: format!(
                "pitch {:.4} mm is implausible against nominal {:.4} mm",
                th[P_PITCH], form.pitch_mm
            ),
        });
    }
    let jtj = Matrix6::from_iterator(ws.normal_matrix().iter().copied());
    Ok((th, jtj))
}

/// Fits the nominal tooth form to every point of one wall (`z` along the axis, `r` radius, mm).
/// `scratch` is reused between calls to avoid allocation.
pub fn fit_wall(
    points: &[[f64; 2]],
    form: &ToothForm,
    scratch: &mut WallScratch,
) -> Result<WallFit, ParamError> {
    let n = points.len();
    let (zmin, zmax) = points
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p[0]), hi.max(p[0]))
        });
    let length = if n > 0 { zmax - zmin } else { 0.0 };
    let min_points = 30;
    let min_length = 1.5 * form.pitch_mm;
    if n < min_points || length < min_length {
        return Err(ParamError::TooFewPoints {
            points: n,
            length_mm: length,
            min_points,
            min_length_mm: min_length,
        });
    }
    let WallScratch {
        pts,
        keep,
        keep_all,
        res,
        teeth,
        zr,
        lm: ws,
        junction_mm,
        smoothing_mm,
    } = scratch;
    let junction_mm = *junction_mm;
    let smoothing_mm = *smoothing_mm;
    let z_ref = points.iter().map(|p| p[0]).sum::<f64>() / n as f64;
    pts.clear();
    pts.extend(points.iter().map(|p| [p[0] - z_ref, p[1]]));
    let pts = &pts[..];

    // Straight line through all points: start for m and b.
    let (mut sz, mut sr, mut szz, mut szr) = (0.0, 0.0, 0.0, 0.0);
    for p in pts {
        sz += p[0];
        sr += p[1];
        szz += p[0] * p[0];
        szr += p[0] * p[1];
    }
    let nf = n as f64;
    let den = nf * szz - sz * sz;
    let b0 = if den.abs() > 1e-12 {
        (nf * szr - sz * sr) / den
    } else {
        0.0
    };
    let p0 = form.pitch_mm;
    let q0 = Shape::new(form).start(form);
    let (shape, z0, m0) = phase_search(&Shape::new(form), pts, b0, q0, p0);
    let mut th = Params::new(m0, b0, z0, p0, q0.0, q0.1);

    // Two rounds: fit all points, then drop outliers beyond 4 robust sigmas and refit.
    keep.clear();
    keep.resize(n, true);
    let mut rms = 0.0;
    let mut used = n;
    let mut cov = Matrix6::<f64>::zeros();
    let mut outlier_lim = f64::INFINITY;
    let mut free = ALL_FREE;
    let mut load_points = 0;
    let mut stab_flanks = 0;
    for round in 0..2 {
        let (t, jtj) = tooth_fit(&shape, pts, keep, th, form, &free, ws)?;
        th = t;
        res.clear();
        res.extend(
            pts.iter()
                .zip(keep.iter())
                .filter(|(_, &k)| k)
                .map(|(p, _)| residual(&shape, &th, p).abs()),
        );
        if round == 0 {
            let sigma = MAD_TO_SIGMA * median(res).unwrap_or(0.0);
            let lim = (4.0 * sigma).max(1e-4);
            outlier_lim = lim;
            used = 0;
            // Also leave out the points near the junctions of arcs and flanks: the centreline
            // extractor's smoothing rounds the curvature step there (it flattens the 3D profile
            // by several micrometres, opposite in the two views); arc centres and flank middles
            // are unbiased and carry the levels and the phase.
            let jx = match shape.kind {
                Kind::Round => junction_mm.unwrap_or(JUNCTION_EXCLUSION_MM),
                Kind::Buttress { .. } => BUTTRESS_CORNER_EXCLUSION_MM,
            };
            for (p, k) in pts.iter().zip(keep.iter_mut()) {
                *k = residual(&shape, &th, p).abs() <= lim
                    && !shape.near_junction(p[0] - th[P_PHASE], &th, jx);
                used += *k as usize;
            }
            if used < min_points {
                return Err(ParamError::FitFailed {
                    reason: format!("only {used} of {n} points agree with the tooth form"),
                });
            }
            if matches!(shape.kind, Kind::Buttress { .. }) {
                load_points = pts
                    .iter()
                    .zip(keep.iter())
                    .filter(|(p, &k)| k && shape.on_load_flank(p[0] - th[P_PHASE], &th))
                    .count();
                free[P_FORM_B] = load_points >= MIN_LOAD_FLANK_POINTS;
                teeth.clear();
                teeth.extend(
                    pts.iter()
                        .zip(keep.iter())
                        .filter(|(_, &k)| k)
                        .filter_map(|(p, _)| shape.stab_flank_tooth(p[0] - th[P_PHASE], &th)),
                );
                teeth.sort_unstable();
                teeth.dedup();
                stab_flanks = teeth.len();
                // One stab flank (and no load flank) gives a tooth position, not a spacing.
                free[P_PITCH] = stab_flanks >= 2 || load_points >= MIN_LOAD_FLANK_POINTS;
                if !free[P_PITCH] {
                    th[P_PITCH] = p0;
                }
            }
        } else {
            let ss = res.iter().map(|r| r * r).sum::<f64>();
            rms = (ss / res.len() as f64).sqrt();
            cov = fit_covariance(&shape, pts, keep, &th, &jtj, &free, zr).ok_or_else(|| {
                ParamError::FitFailed {
                    reason: format!(
                        "the wall's {used} points do not determine the tooth form \
                         (singular normal matrix)"
                    ),
                }
            })?;
        }
    }

    // Slope (round forms) from a refit over every inlier point, junction zones included: the
    // junction bias repeats with every tooth and leaves the slope alone, while the slope's
    // speckle error falls with the points (twin, 12 captures x 8 frames: per-section taper SD
    // 1.07 -> 0.91 mm/m). Buttress corners are sharp and their bias differs between the load and
    // the stab flank, so the buttress slope keeps the fit without its corners.
    let (mut slope, mut u_slope) = (th[P_SLOPE], cov[(P_SLOPE, P_SLOPE)].max(0.0).sqrt());
    if matches!(shape.kind, Kind::Round) {
        keep_all.clear();
        keep_all.extend(
            pts.iter()
                .map(|p| residual(&shape, &th, p).abs() <= outlier_lim),
        );
        if keep_all.iter().filter(|&&k| k).count() > used {
            if let Ok((t2, jtj2)) = tooth_fit(&shape, pts, keep_all, th, form, &ALL_FREE, ws) {
                if let Some(c2) = fit_covariance(&shape, pts, keep_all, &t2, &jtj2, &ALL_FREE, zr) {
                    slope = t2[P_SLOPE];
                    u_slope = c2[(P_SLOPE, P_SLOPE)].max(0.0).sqrt();
                }
            }
        }
    }

    // Per-tooth positions: shift of each tooth's form alone along z.
    let (crest_l, root_l) = shape.levels(form, &th);
    let teeth = tooth_positions(&shape, pts, keep, &th, z_ref, (crest_l, root_l));
    let mut crest_env = th[P_CENTRE] + crest_l;
    let mut root_env = th[P_CENTRE] + root_l;
    // The blur smooths the profile along the line: an arc of curvature k moves towards the
    // mean by k s^2 / 2 (crest outwards, root inwards), which the form's free arc radii do not
    // take up; put both levels back (round forms; buttress corners are sharp).
    if let (Kind::Round, Some(s)) = (shape.kind, smoothing_mm) {
        let rc = form
            .radius_for_truncation(form.crest_truncation_mm)
            .max(0.05);
        let rr = form
            .radius_for_truncation(form.root_truncation_mm)
            .max(0.05);
        crest_env -= s * s / (2.0 * rc);
        root_env += s * s / (2.0 * rr);
    }
    let mut tooth_height = teeth.height_offset_mm;
    for h in tooth_height.iter_mut() {
        *h += root_env - crest_env;
    }
    // d(height)/d(p, q4, q5) for its standard uncertainty.
    let dh = match shape.kind {
        Kind::Round => {
            let k = 1.0 / shape.sin_psi - 1.0;
            [2.0 * shape.half_h / shape.p_form, -k, -k]
        }
        Kind::Buttress { .. } => [0.0, 1.0, 0.0],
    };
    let mut var_h = 0.0;
    for (i, a) in dh.iter().enumerate() {
        for (j, b) in dh.iter().enumerate() {
            var_h += a * b * cov[(P_PITCH + i, P_PITCH + j)];
        }
    }
    let (crest_f, root_f) = match shape.kind {
        Kind::Round => (
            form.truncation_for_radius(th[P_FORM_A]),
            form.truncation_for_radius(th[P_FORM_B]),
        ),
        Kind::Buttress { .. } => (0.0, 0.0),
    };
    // Crest apex nearest the reference.
    let z0 = th[P_PHASE] - th[P_PITCH] * (th[P_PHASE] / th[P_PITCH]).round();
    Ok(WallFit {
        z_ref_mm: z_ref,
        centre_radius_mm: th[P_CENTRE],
        slope,
        crest_z_mm: z_ref + z0,
        pitch_mm: th[P_PITCH],
        crest_truncation_mm: crest_f,
        root_truncation_mm: root_f,
        thread_height_mm: root_env - crest_env,
        crest_envelope_mm: crest_env,
        root_envelope_mm: root_env,
        tooth_z_mm: teeth.z_mm,
        tooth_height_mm: tooth_height,
        tooth_crest_offset_mm: teeth.crest_offset_mm,
        deviation_z_mm: teeth.deviation_z_mm,
        deviation_mm: teeth.deviation_mm,
        rms_um: rms * 1e3,
        points_used: used,
        length_mm: length,
        u_pitch_mm: if free[P_PITCH] {
            cov[(P_PITCH, P_PITCH)].max(0.0).sqrt()
        } else {
            f64::INFINITY
        },
        u_slope,
        u_height_mm: var_h.max(0.0).sqrt(),
        load_flank_points: load_points,
        stab_flanks,
        crest_flat_fitted: free[P_FORM_B],
        pitch_fitted: free[P_PITCH],
    })
}

/// Covariance of the fitted parameters over the kept points: residual variance x (J^T J)^-1,
/// inflated by [`residual_correlation_factor`] (neighbouring centreline points share speckle
/// and smoothing, so they are not independent). Held parameters (`free[k]` false) are left
/// out of the inverse and get zero (co)variance: they were not estimated. None when the normal
/// matrix of the free parameters is singular or not positive on its diagonal.
fn fit_covariance(
    shape: &Shape,
    pts: &[[f64; 2]],
    keep: &[bool],
    th: &Params,
    jtj: &Matrix6<f64>,
    free: &[bool; N_PARAMS],
    zr: &mut Vec<(f64, f64)>,
) -> Option<Matrix6<f64>> {
    let (ss, n) = pts
        .iter()
        .zip(keep)
        .filter(|(_, &k)| k)
        .fold((0.0, 0usize), |(s, n), (p, _)| {
            (s + residual(shape, th, p).powi(2), n + 1)
        });
    let nfree = free.iter().filter(|&&f| f).count();
    let dof = (n as f64 - nfree as f64).max(1.0);
    let k = residual_correlation_factor(shape, pts, keep, th, zr);
    let mut a = *jtj;
    for i in 0..6 {
        for j in 0..6 {
            if !free[i] || !free[j] {
                a[(i, j)] = if i == j { 1.0 } else { 0.0 };
            }
        }
    }
    let mut inv = a.try_inverse()?;
    for i in 0..6 {
        for j in 0..6 {
            if !free[i] || !free[j] {
                inv[(i, j)] = 0.0;
            }
        }
    }
    let ok = (0..6).all(|i| !free[i] || (inv[(i, i)].is_finite() && inv[(i, i)] > 0.0));
    ok.then(|| inv * (ss / dof * k))
}

/// Longest lag of the residual autocorrelation summed by [`residual_correlation_factor`].
pub const RESIDUAL_CORRELATION_MAX_LAG: usize = 40;

/// Variance inflation of a least-squares estimate from residuals correlated along the wall:
/// 1 + 2 sum of the lag autocorrelations of the residuals taken in axial order (summed while
/// positive, up to [`RESIDUAL_CORRELATION_MAX_LAG`] points), i.e. the ratio of the points to the
/// effective number of independent ones; at least 1. `zr` is scratch.
fn residual_correlation_factor(
    shape: &Shape,
    pts: &[[f64; 2]],
    keep: &[bool],
    th: &Params,
    zr: &mut Vec<(f64, f64)>,
) -> f64 {
    zr.clear();
    zr.extend(
        pts.iter()
            .zip(keep)
            .filter(|(_, &k)| k)
            .map(|(p, _)| (p[0], residual(shape, th, p))),
    );
    if zr.len() < 3 * RESIDUAL_CORRELATION_MAX_LAG {
        return 1.0;
    }
    zr.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
    let n = zr.len() as f64;
    let mean = zr.iter().map(|e| e.1).sum::<f64>() / n;
    for e in zr.iter_mut() {
        e.1 -= mean;
    }
    let c0 = zr.iter().map(|x| x.1 * x.1).sum::<f64>();
    if c0 <= 0.0 {
        return 1.0;
    }
    let mut sum = 0.0;
    for lag in 1..=RESIDUAL_CORRELATION_MAX_LAG {
        let rho = zr
            .iter()
            .zip(&zr[lag..])
            .map(|(a, b)| a.1 * b.1)
            .sum::<f64>()
            / c0;
        if rho <= 0.0 {
            break;
        }
        sum += rho;
    }
    (1.0 + 2.0 * sum).max(1.0)
}

/// Axial position of every tooth seen over most of its period, from a 1-parameter shift fit.
fn tooth_positions(
    shape: &Shape,
    pts: &[[f64; 2]],
    keep: &[bool],
    th: &Params,
    z_ref: f64,
    levels: (f64, f64),
) -> ToothScan {
    let p = th[P_PITCH];
    // Group points by tooth index (a tooth = one period centred on its crest apex).
    let idx = |z: f64| ((z - th[P_PHASE]) / p).round() as i64;
    let (mut lo, mut hi) = (i64::MAX, i64::MIN);
    for (q, _) in pts.iter().zip(keep).filter(|(_, &k)| k) {
        let i = idx(q[0]);
        lo = lo.min(i);
        hi = hi.max(i);
    }
    let mut out = ToothScan::default();
    if lo > hi {
        return out;
    }
    // Every tooth whose period the wall covers (kept points or not: a dent's points are
    // outliers of the form fit): its largest departure from the form, as the mean residual of
    // the worst two adjacent eighths of the period (one stray point cannot make it). The last
    // [`DEVIATION_LINE_END_MM`] of the line at either end is left out: there the line's image
    // is cut (at the prism base it meets the next face's line) and its points lie up to 0.3 mm
    // off the wall, enough to make a clean end period look dented.
    let (mut all_lo, mut all_hi) = (i64::MAX, i64::MIN);
    let (mut z_lo, mut z_hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for q in pts {
        z_lo = z_lo.min(q[0]);
        z_hi = z_hi.max(q[0]);
    }
    let inner = |q: &&[f64; 2]| {
        q[0] >= z_lo + DEVIATION_LINE_END_MM && q[0] <= z_hi - DEVIATION_LINE_END_MM
    };
    for q in pts.iter().filter(inner) {
        let i = idx(q[0]);
        all_lo = all_lo.min(i);
        all_hi = all_hi.max(i);
    }
    for t in all_lo..=all_hi {
        let centre = th[P_PHASE] + t as f64 * p;
        let (mut sum, mut cnt) = ([0.0f64; DEVIATION_BINS], [0usize; DEVIATION_BINS]);
        for q in pts.iter().filter(inner).filter(|q| idx(q[0]) == t) {
            let x = (q[0] - centre) / p + 0.5;
            let b = ((x * DEVIATION_BINS as f64) as usize).min(DEVIATION_BINS - 1);
            sum[b] += residual(shape, th, q);
            cnt[b] += 1;
        }
        if cnt.iter().any(|&c| c < 3) {
            continue; // the wall's end: the period is not covered
        }
        let dev = (0..DEVIATION_BINS - 1)
            .map(|b| (b, (sum[b] + sum[b + 1]) / (cnt[b] + cnt[b + 1]) as f64))
            .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()));
        if let Some((b, d)) = dev {
            let z_bin = centre + p * ((b as f64 + 1.0) / DEVIATION_BINS as f64 - 0.5);
            if out.deviation_z_mm.push(z_ref + z_bin) {
                out.deviation_mm.push(d);
            }
        }
    }
    let (crest_l, root_l) = levels;
    let band = 0.1 * (root_l - crest_l).abs();
    for t in lo..=hi {
        let centre = th[P_PHASE] + t as f64 * p;
        // Coverage: need points on both flanks across most of the period.
        let (mut zl, mut zh, mut cnt) = (f64::INFINITY, f64::NEG_INFINITY, 0usize);
        for (q, _) in pts.iter().zip(keep).filter(|(_, &k)| k) {
            if idx(q[0]) == t {
                zl = zl.min(q[0] - centre);
                zh = zh.max(q[0] - centre);
                cnt += 1;
            }
        }
        if cnt < 10 || zl > -0.35 * p || zh < 0.35 * p {
            continue;
        }
        let mut delta = 0.0;
        for _ in 0..6 {
            let (mut g, mut hh) = (0.0, 0.0);
            for (q, _) in pts.iter().zip(keep).filter(|(_, &k)| k) {
                if idx(q[0]) != t {
                    continue;
                }
                let zeta = q[0] - th[P_PHASE] - delta;
                let f = th[P_CENTRE]
                    + th[P_SLOPE] * q[0]
                    + shape.value(zeta, p, th[P_FORM_A], th[P_FORM_B]);
                let h = 1e-4;
                let d = -(shape.value(zeta + h, p, th[P_FORM_A], th[P_FORM_B])
                    - shape.value(zeta - h, p, th[P_FORM_A], th[P_FORM_B]))
                    / (2.0 * h);
                g += d * (q[1] - f);
                hh += d * d;
            }
            if hh <= 0.0 {
                break;
            }
            let step = g / hh;
            delta += step.clamp(-0.1 * p, 0.1 * p);
            if step.abs() < 1e-9 {
                break;
            }
        }
        // The tooth's own height: the fitted height plus the mean residuals of its root zone
        // less those of its crest zone (points within a tenth of the height of each level).
        let (mut rc, mut nc, mut rr, mut nr) = (0.0, 0usize, 0.0, 0usize);
        for (q, _) in pts.iter().zip(keep).filter(|(_, &k)| k) {
            if idx(q[0]) != t {
                continue;
            }
            let zeta = q[0] - th[P_PHASE] - delta;
            let v = shape.value(zeta, p, th[P_FORM_A], th[P_FORM_B]);
            let e = q[1] - (th[P_CENTRE] + th[P_SLOPE] * q[0] + v);
            if (v - crest_l).abs() < band {
                rc += e;
                nc += 1;
            } else if (root_l - v).abs() < band {
                rr += e;
                nr += 1;
            }
        }
        let crest = if nc >= 3 { rc / nc as f64 } else { f64::NAN };
        let dh = if nr >= 3 {
            rr / nr as f64 - crest
        } else {
            f64::NAN
        };
        if out.z_mm.push(z_ref + centre + delta) {
            out.height_offset_mm.push(dh);
            out.crest_offset_mm.push(crest);
        }
    }
    out
}

/// Bins of a tooth's period over which [`WallFit::deviation_mm`] averages residuals.
const DEVIATION_BINS: usize = 8;

/// Length of line left out of [`WallFit::deviation_mm`] at each end of the wall, mm. On the
/// twin at full resolution the last 0.03-0.06 mm at the prism-base end (where the face's line
/// meets the next face's in the image) lie 0.1-0.3 mm off the wall, the first ones at the other
/// end up to 0.07 mm (docs/measurement.md, "Anomalies at the ends of a frame").
pub const DEVIATION_LINE_END_MM: f64 = 0.1;

/// Per-tooth results of [`tooth_positions`].
#[derive(Default)]
struct ToothScan {
    z_mm: WallTeeth,
    height_offset_mm: WallTeeth,
    crest_offset_mm: WallTeeth,
    deviation_z_mm: WallTeeth,
    deviation_mm: WallTeeth,
}
