//! Thread parameters per API Spec 5B (paper Sec. 5.3) from measured 3D wall profiles:
//! a fit of the nominal tooth form to every point of a wall (crest and root envelopes, pitch
//! line, pitch, truncations), then per section (two opposite walls) the middle meridian,
//! taper on diameter and thread height perpendicular to the axis, then a verdict.
//!
//! Wall coordinates: `z` along the thread axis (mm), `r` the distance from the axis (mm). For a
//! box (internal) thread the crests are the points nearest the axis (minor diameter), the
//! roots the farthest.
//!
//! The paper regresses a few crest and root points into envelopes; here the whole wall is fitted
//! with the form (straight 60-degree flanks, crest and root arcs tangent to them), so the
//! envelopes are the lines r = m + b z + (crest or root level) of the fitted form, and every
//! lit point contributes to height, taper and pitch.

use nalgebra::{Matrix6, Vector6};

/// Errors from fitting thread parameters.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    /// Too few points or too short a wall to fit the tooth form.
    #[error("wall has {points} points over {length_mm:.2} mm: need at least {min_points} points over {min_length_mm:.2} mm (about 1.5 teeth)")]
    TooFewPoints {
        /// Points given.
        points: usize,
        /// Axial length covered, mm.
        length_mm: f64,
        /// Points needed.
        min_points: usize,
        /// Length needed, mm.
        min_length_mm: f64,
    },
    /// The fit did not converge to a plausible tooth form.
    #[error("tooth-form fit failed: {reason}")]
    FitFailed {
        /// Why.
        reason: String,
    },
}

/// Which tooth section a [`ToothForm`] describes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FormKind {
    /// Symmetric flanks at `flank_half_angle_deg` with crest and root arcs tangent to them
    /// (API round threads).
    Round,
    /// API buttress: flat crest and root joined by a load flank and a stab flank, each at its
    /// angle from the radial direction (the twin's `ToothShape::Buttress`).
    Buttress {
        /// Load flank angle from the radial direction, degrees.
        load_flank_deg: f64,
        /// Stab flank angle from the radial direction, degrees.
        stab_flank_deg: f64,
        /// Thread height crest to root, mm.
        height_mm: f64,
    },
}

/// Nominal tooth form of a thread: a round form (symmetric flanks, crest and root arcs) or a
/// buttress form (flat crest and root, unequal flanks).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToothForm {
    /// Nominal pitch, mm.
    pub pitch_mm: f64,
    /// Flank half-angle (30 degrees for a 60-degree round thread), degrees.
    pub flank_half_angle_deg: f64,
    /// Crest truncation below the sharp V (round forms), mm.
    pub crest_truncation_mm: f64,
    /// Root truncation above the sharp V (round forms), mm.
    pub root_truncation_mm: f64,
    /// Round or buttress.
    pub kind: FormKind,
}

impl ToothForm {
    /// Sharp-V height H = p / (2 tan psi), mm.
    pub fn sharp_v_height_mm(&self) -> f64 {
        self.pitch_mm / (2.0 * self.flank_half_angle_deg.to_radians().tan())
    }

    /// Thread height (crest to root) of this form, mm.
    pub fn thread_height_mm(&self) -> f64 {
        match self.kind {
            FormKind::Round => {
                self.sharp_v_height_mm() - self.crest_truncation_mm - self.root_truncation_mm
            }
            FormKind::Buttress { height_mm, .. } => height_mm,
        }
    }

    /// Crest flat width of a buttress form with crest and root flats of equal width (the
    /// twin's convention, [U]), mm; 0 for round forms.
    pub fn crest_flat_mm(&self) -> f64 {
        match self.kind {
            FormKind::Round => 0.0,
            FormKind::Buttress {
                load_flank_deg,
                stab_flank_deg,
                height_mm,
            } => {
                let w = height_mm
                    * (load_flank_deg.to_radians().tan() + stab_flank_deg.to_radians().tan());
                0.5 * (self.pitch_mm - w)
            }
        }
    }

    /// Arc radius that gives truncation `f` below the sharp V: f = rho (1/sin psi - 1).
    fn radius_for_truncation(&self, f: f64) -> f64 {
        let s = self.flank_half_angle_deg.to_radians().sin();
        f / (1.0 / s - 1.0)
    }

    /// Truncation of an arc of radius `rho` tangent to both flanks.
    fn truncation_for_radius(&self, rho: f64) -> f64 {
        let s = self.flank_half_angle_deg.to_radians().sin();
        rho * (1.0 / s - 1.0)
    }
}

/// A tolerance band around a nominal value: value must lie in [nominal + minus, nominal + plus].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tolerance {
    /// Lower deviation (negative or zero).
    pub minus: f64,
    /// Upper deviation (positive or zero).
    pub plus: f64,
}

/// What the measurement needs to know of a thread: its form, nominal values and tolerances.
#[derive(Debug, Clone, PartialEq)]
pub struct ThreadNominal {
    /// Short name, e.g. `api-10rd`.
    pub name: String,
    /// Nominal tooth form.
    pub form: ToothForm,
    /// Nominal taper on diameter, mm/m.
    pub taper_mm_per_m: f64,
    /// Tolerance of the lead error per inch, mm.
    pub lead_per_inch_tol_mm: Tolerance,
    /// Tolerance of the taper around nominal, mm/m.
    pub taper_tol_mm_per_m: Tolerance,
    /// Tolerance of the thread height around nominal, mm.
    pub height_tol_mm: Tolerance,
}

impl ThreadNominal {
    /// From the project's thread table ([`crate::thread::spec`]): round forms (8 and 10
    /// round) and buttress.
    pub fn from_spec(spec: &crate::thread::spec::ThreadSpec) -> ThreadNominal {
        use crate::thread::spec::ToothShape;
        let (fc, fr, half, kind) = match spec.shape {
            ToothShape::Round {
                crest_truncation_mm,
                root_truncation_mm,
            } => (
                crest_truncation_mm,
                root_truncation_mm,
                0.5 * spec.included_angle_deg,
                FormKind::Round,
            ),
            ToothShape::Buttress {
                load_flank_deg,
                stab_flank_deg,
            } => (
                0.0,
                0.0,
                0.5 * spec.included_angle_deg,
                FormKind::Buttress {
                    load_flank_deg,
                    stab_flank_deg,
                    height_mm: spec.thread_height_mm,
                },
            ),
        };
        let t = &spec.tolerances;
        ThreadNominal {
            name: spec.form.name().to_string(),
            form: ToothForm {
                pitch_mm: spec.pitch_mm,
                flank_half_angle_deg: half,
                crest_truncation_mm: fc,
                root_truncation_mm: fr,
                kind,
            },
            taper_mm_per_m: spec.taper_mm_per_m,
            lead_per_inch_tol_mm: Tolerance {
                minus: -t.lead_per_in_mm,
                plus: t.lead_per_in_mm,
            },
            taper_tol_mm_per_m: Tolerance {
                minus: -t.taper_minus_mm_per_m,
                plus: t.taper_plus_mm_per_m,
            },
            height_tol_mm: Tolerance {
                minus: -t.height_minus_mm,
                plus: t.height_plus_mm,
            },
        }
    }

    /// API round thread (8 or 10 turns per inch). Figures as in docs/ api-threads.md:
    /// pitch, height and taper [S]; truncations 0.120 p + 0.005 in / 0.120 p + 0.002 in [U];
    /// tolerances lead +-0.003 in/in [S], taper +0.0052/-0.0026 in/in [U], height
    /// +0.002/-0.004 in [U]. Used until `thread::spec` supplies them.
    pub fn api_round(turns_per_inch: u32) -> ThreadNominal {
        let inch = 25.4;
        let p = inch / turns_per_inch as f64;
        ThreadNominal {
            name: format!("api-{turns_per_inch}rd"),
            form: ToothForm {
                pitch_mm: p,
                flank_half_angle_deg: 30.0,
                crest_truncation_mm: 0.120 * p + 0.005 * inch,
                root_truncation_mm: 0.120 * p + 0.002 * inch,
                kind: FormKind::Round,
            },
            taper_mm_per_m: 62.5,
            lead_per_inch_tol_mm: Tolerance {
                minus: -0.003 * inch,
                plus: 0.003 * inch,
            },
            taper_tol_mm_per_m: Tolerance {
                minus: -2.6,
                plus: 5.2,
            },
            height_tol_mm: Tolerance {
                minus: -0.004 * inch,
                plus: 0.002 * inch,
            },
        }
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
    /// Axial positions of the individual teeth found (crest apexes), mm, ascending.
    pub tooth_z_mm: Vec<f64>,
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
    pub fn per_tooth_pitch_mm(&self) -> Vec<f64> {
        self.tooth_z_mm.windows(2).map(|w| w[1] - w[0]).collect()
    }

    /// Radius of the pitch line (midway between crest and root envelopes) at z, mm.
    pub fn pitch_line_mm(&self, z_mm: f64) -> f64 {
        0.5 * (self.crest_envelope_mm + self.root_envelope_mm) + self.slope * (z_mm - self.z_ref_mm)
    }
}

/// Section kind inside the model, with its constants.
#[derive(Clone, Copy)]
enum Kind {
    Round,
    /// Buttress: tan of the load and stab flank angles; `mirror` when the load flank faces -z.
    Buttress {
        tl: f64,
        ts: f64,
        mirror: bool,
    },
}

/// Shape constants of the form used inside the model.
#[derive(Clone, Copy)]
struct Shape {
    p_form: f64,
    half_h: f64,
    cot_psi: f64,
    sin_psi: f64,
    cos_psi: f64,
    kind: Kind,
}

impl Shape {
    fn new(form: &ToothForm) -> Shape {
        let psi = form.flank_half_angle_deg.to_radians();
        let kind = match form.kind {
            FormKind::Round => Kind::Round,
            FormKind::Buttress {
                load_flank_deg,
                stab_flank_deg,
                ..
            } => Kind::Buttress {
                tl: load_flank_deg.to_radians().tan(),
                ts: stab_flank_deg.to_radians().tan(),
                mirror: false,
            },
        };
        Shape {
            p_form: form.pitch_mm,
            half_h: 0.5 * form.sharp_v_height_mm(),
            cot_psi: 1.0 / psi.tan(),
            sin_psi: psi.sin(),
            cos_psi: psi.cos(),
            kind,
        }
    }

    /// The same shape with the buttress load flank facing the other way along z.
    fn mirrored(&self) -> Shape {
        let mut s = *self;
        if let Kind::Buttress { tl, ts, mirror } = s.kind {
            s.kind = Kind::Buttress {
                tl,
                ts,
                mirror: !mirror,
            };
        }
        s
    }

    /// Start values of the two form parameters (q4, q5): round (crest arc radius, root arc
    /// radius); buttress (height, crest flat width).
    fn start(&self, form: &ToothForm) -> (f64, f64) {
        match self.kind {
            Kind::Round => (
                form.radius_for_truncation(form.crest_truncation_mm),
                form.radius_for_truncation(form.root_truncation_mm),
            ),
            Kind::Buttress { .. } => (form.thread_height_mm(), form.crest_flat_mm()),
        }
    }

    /// Keeps the form parameters of `th` physical.
    fn clamp(&self, th: &mut Params) {
        match self.kind {
            Kind::Round => {
                let rmax = 0.24 * self.p_form / self.cos_psi;
                th[4] = th[4].clamp(0.0, rmax);
                th[5] = th[5].clamp(0.0, rmax);
            }
            Kind::Buttress { tl, ts, .. } => {
                th[4] = th[4].clamp(0.1, 0.5 * self.p_form);
                th[5] = th[5].clamp(0.0, (th[3] - th[4] * (tl + ts)).max(0.0));
            }
        }
    }

    /// Crest and root levels of the fitted form relative to the centre line m, mm.
    fn levels(&self, form: &ToothForm, th: &Params) -> (f64, f64) {
        match self.kind {
            Kind::Round => {
                let half_h = self.half_h * th[3] / self.p_form;
                (
                    -half_h + form.truncation_for_radius(th[4]),
                    half_h - form.truncation_for_radius(th[5]),
                )
            }
            Kind::Buttress { .. } => (-0.5 * th[4], 0.5 * th[4]),
        }
    }

    /// True where the point at `zeta` from a crest lies within `jx` of a junction of the
    /// section's pieces (where the extractor's smoothing rounds the profile).
    fn near_junction(&self, zeta: f64, th: &Params, jx: f64) -> bool {
        let p = th[3];
        match self.kind {
            Kind::Round => {
                let a = (zeta - p * (zeta / p).round()).abs();
                let ac = th[4] * self.cos_psi;
                let ar = 0.5 * p - th[5] * self.cos_psi;
                (a - ac).abs() < jx || (a - ar).abs() < jx
            }
            Kind::Buttress { tl, ts, mirror } => {
                let (h, cw) = (th[4], th[5]);
                let z = if mirror { -zeta } else { zeta };
                let x = (z + 0.5 * cw).rem_euclid(p);
                [0.0, cw, cw + h * tl, p - h * ts, p]
                    .iter()
                    .any(|c| (x - c).abs() < jx)
            }
        }
    }

    /// Index of the tooth whose buttress stab flank holds the point at `zeta` from a crest
    /// (None off the stab flanks and for round forms).
    fn stab_flank_tooth(&self, zeta: f64, th: &Params) -> Option<i64> {
        match self.kind {
            Kind::Round => None,
            Kind::Buttress { ts, mirror, .. } => {
                let (p, h, cw) = (th[3], th[4], th[5]);
                let z = if mirror { -zeta } else { zeta };
                let u = z + 0.5 * cw;
                let k = (u / p).floor();
                (u - k * p > p - h * ts).then_some(k as i64)
            }
        }
    }

    /// True where the point at `zeta` from a crest lies on a buttress load flank (never for
    /// round forms).
    fn on_load_flank(&self, zeta: f64, th: &Params) -> bool {
        match self.kind {
            Kind::Round => false,
            Kind::Buttress { tl, mirror, .. } => {
                let (p, h, cw) = (th[3], th[4], th[5]);
                let z = if mirror { -zeta } else { zeta };
                let x = (z + 0.5 * cw).rem_euclid(p);
                x > cw && x < cw + h * tl
            }
        }
    }

    /// Weight of a point's radial residual: 1 for round forms (as measured on the twin), and
    /// 1/(1 + slope^2) for buttress, which makes the residual the distance normal to the
    /// profile (the near-radial load flank would otherwise dominate).
    #[inline]
    fn weight(&self, slope: f64) -> f64 {
        match self.kind {
            Kind::Round => 1.0,
            Kind::Buttress { .. } => 1.0 / (1.0 + slope * slope),
        }
    }

    /// Tooth profile relative to the centre line at axial offset `zeta` from a crest, for
    /// tooth spacing `p_space` and form parameters (q4, q5).
    #[inline]
    fn value(&self, zeta: f64, p_space: f64, q4: f64, q5: f64) -> f64 {
        match self.kind {
            Kind::Round => self.round_value(zeta, p_space, q4, q5),
            Kind::Buttress { .. } => self.value_grad(zeta, p_space, q4, q5)[0],
        }
    }

    /// [`Shape::value`] and its derivatives by (zeta, p_space, q4, q5).
    #[inline]
    fn value_grad(&self, zeta: f64, p: f64, q4: f64, q5: f64) -> [f64; 5] {
        match self.kind {
            Kind::Round => self.round_value_grad(zeta, p, q4, q5),
            Kind::Buttress { tl, ts, mirror } => {
                if mirror {
                    let g = buttress_value_grad(-zeta, p, q4, q5, tl, ts);
                    [g[0], -g[1], g[2], g[3], g[4]]
                } else {
                    buttress_value_grad(zeta, p, q4, q5, tl, ts)
                }
            }
        }
    }

    /// Round tooth profile relative to the sharp-V centre line at axial offset `zeta` from a
    /// crest apex: the V with its crest arc (radius `rc`) and root arc (radius `rr`) tangent
    /// to the flanks. Teeth repeat every `p_space`; the flanks keep their angle, so the sharp-V
    /// height follows the spacing (a lead error moves the teeth, the tool form stays).
    #[inline]
    fn round_value(&self, zeta: f64, p_space: f64, rc: f64, rr: f64) -> f64 {
        let zm = zeta - p_space * (zeta / p_space).round();
        let a = zm.abs();
        let half_h = self.half_h * (p_space / self.p_form);
        if a <= rc * self.cos_psi {
            let c = -half_h + rc / self.sin_psi;
            return c - (rc * rc - a * a).max(0.0).sqrt();
        }
        let e = 0.5 * p_space - a;
        if e <= rr * self.cos_psi {
            let c = half_h - rr / self.sin_psi;
            return c + (rr * rr - e * e).max(0.0).sqrt();
        }
        -half_h + self.cot_psi * a
    }

    /// [`Shape::round_value`] and its derivatives by (zeta, p_space, rc, rr).
    #[inline]
    fn round_value_grad(&self, zeta: f64, p: f64, rc: f64, rr: f64) -> [f64; 5] {
        let k = (zeta / p).round();
        let zm = zeta - p * k;
        let a = zm.abs();
        let sgn = if zm >= 0.0 { 1.0 } else { -1.0 };
        let (da_dz, da_dp) = (sgn, -k * sgn);
        let c0 = self.half_h / self.p_form;
        if a <= rc * self.cos_psi {
            let q = (rc * rc - a * a).max(1e-18).sqrt();
            let v = -c0 * p + rc / self.sin_psi - q;
            let dv_da = a / q;
            return [
                v,
                dv_da * da_dz,
                -c0 + dv_da * da_dp,
                1.0 / self.sin_psi - rc / q,
                0.0,
            ];
        }
        let e = 0.5 * p - a;
        if e <= rr * self.cos_psi {
            let q = (rr * rr - e * e).max(1e-18).sqrt();
            let v = c0 * p - rr / self.sin_psi + q;
            let dv_de = -e / q;
            return [
                v,
                dv_de * (-da_dz),
                c0 + dv_de * (0.5 - da_dp),
                0.0,
                -1.0 / self.sin_psi + rr / q,
            ];
        }
        [
            -c0 * p + self.cot_psi * a,
            self.cot_psi * da_dz,
            -c0 + self.cot_psi * da_dp,
            0.0,
            0.0,
        ]
    }
}

/// Buttress section relative to the centre line (crest flat at -h/2, root flat at +h/2) at
/// `zeta` from the crest flat's centre, with its derivatives by (zeta, p, h, crest flat width).
/// Going +z from the crest: crest flat `cw`, load flank (width h tan(load)), root flat, stab
/// flank (width h tan(stab)) back to the next crest; the flank angles stay, the root flat
/// takes up the rest of the pitch.
#[inline]
fn buttress_value_grad(zeta: f64, p: f64, h: f64, cw: f64, tl: f64, ts: f64) -> [f64; 5] {
    let u = zeta + 0.5 * cw;
    let k = (u / p).floor();
    let x = u - k * p;
    if x <= cw {
        [-0.5 * h, 0.0, 0.0, -0.5, 0.0]
    } else if x <= cw + h * tl {
        // v = -h/2 + (x - cw)/tl, x = zeta + cw/2 - k p.
        [-0.5 * h + (x - cw) / tl, 1.0 / tl, -k / tl, -0.5, -0.5 / tl]
    } else if x <= p - h * ts {
        [0.5 * h, 0.0, 0.0, 0.5, 0.0]
    } else {
        // v = -h/2 - (x - p)/ts.
        [
            -0.5 * h - (x - p) / ts,
            -1.0 / ts,
            (k + 1.0) / ts,
            -0.5,
            -0.5 / ts,
        ]
    }
}

/// Half-width of the axial zone left out of the fit around each arc-flank junction, mm.
/// Measured on the twin (noise-free reference frame, api-10rd): the height bias is -6.1 um with
/// all points, -2.2 um at 0.10 mm, -0.9 um at 0.15 mm, -0.5 um at 0.20 mm; 0.15 mm keeps about
/// half the points.
pub const JUNCTION_EXCLUSION_MM: f64 = 0.15;

/// Half-width of the zone left out around each corner of the buttress section, mm (its
/// corners are sharp; the extractor rounds them). Twin, 3 buttress frames (seeds 61-63): mean
/// |error| pitch 2.4/1.6/2.8/2.4 um, height 2.1/1.4/1.3/1.5 um at 0/0.03/0.06/0.10 mm; the
/// load flank is only 0.08 mm wide, so a wider zone removes it and the phase weakens.
pub const BUTTRESS_CORNER_EXCLUSION_MM: f64 = 0.03;

/// Fewest kept load-flank points for the buttress crest flat width (q5) to be fitted. The
/// width shows only in where the load flank sits against the stab flank: without the load
/// flank (hidden from one view on the reference rig, docs/measurement.md) the phase z0 and the
/// width move the stab flanks the same way (J^T J singular along dz0 = dcw/2), so the width is
/// held at the first round's value and left out of the covariance; the pitch and the height
/// do not depend on it.
pub const MIN_LOAD_FLANK_POINTS: usize = 3;

/// All six parameters fitted.
const ALL_FREE: [bool; 6] = [true; 6];

/// Parameter vector: [m, b, z0, p, q4, q5] (round: q4, q5 = crest and root arc radii;
/// buttress: height and crest flat width).
type Params = Vector6<f64>;

#[inline]
fn model(shape: &Shape, th: &Params, z: f64) -> f64 {
    th[0] + th[1] * z + shape.value(z - th[2], th[3], th[4], th[5])
}

/// Weighted residual of one point (normal distance for buttress, radial for round).
#[inline]
fn residual(shape: &Shape, th: &Params, p: &[f64; 2]) -> f64 {
    match shape.kind {
        Kind::Round => p[1] - model(shape, th, p[0]),
        Kind::Buttress { .. } => {
            let g = shape.value_grad(p[0] - th[2], th[3], th[4], th[5]);
            (p[1] - th[0] - th[1] * p[0] - g[0]) * shape.weight(g[1]).sqrt()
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

/// Fits the nominal tooth form to every point of one wall (`z` along the axis, `r` radius, mm).
/// `scratch` is reused between calls to avoid allocation.
pub fn fit_wall(
    points: &[[f64; 2]],
    form: &ToothForm,
    scratch: &mut Vec<[f64; 2]>,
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
    let z_ref = points.iter().map(|p| p[0]).sum::<f64>() / n as f64;
    scratch.clear();
    scratch.extend(points.iter().map(|p| [p[0] - z_ref, p[1]]));

    // Straight line through all points: start for m and b.
    let (mut sz, mut sr, mut szz, mut szr) = (0.0, 0.0, 0.0, 0.0);
    for p in scratch.iter() {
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
    let (shape, z0, m0) = phase_search(&Shape::new(form), scratch, b0, q0, p0);
    let mut th = Params::new(m0, b0, z0, p0, q0.0, q0.1);

    // Two rounds: fit all points, then drop outliers beyond 4 robust sigmas and refit.
    let mut keep = vec![true; n];
    let mut rms = 0.0;
    let mut used = n;
    let mut cov = Matrix6::<f64>::zeros();
    let mut outlier_lim = f64::INFINITY;
    let mut free = ALL_FREE;
    let mut load_points = 0;
    let mut stab_flanks = 0;
    for round in 0..2 {
        let (t, jtj) = levenberg_marquardt(&shape, scratch, &keep, th, form, &free)?;
        th = t;
        let mut res: Vec<f64> = scratch
            .iter()
            .zip(&keep)
            .filter(|(_, &k)| k)
            .map(|(p, _)| residual(&shape, &th, p).abs())
            .collect();
        res.sort_by(|a, b| a.total_cmp(b));
        let sigma = 1.4826 * res[res.len() / 2];
        if round == 0 {
            let lim = (4.0 * sigma).max(1e-4);
            outlier_lim = lim;
            used = 0;
            // Also leave out the points near the junctions of arcs and flanks: the centreline
            // extractor's smoothing rounds the curvature step there (it flattens the 3D profile
            // by several micrometres, opposite in the two views); arc centres and flank middles
            // are unbiased and carry the levels and the phase.
            let jx = match shape.kind {
                Kind::Round => JUNCTION_EXCLUSION_MM,
                Kind::Buttress { .. } => BUTTRESS_CORNER_EXCLUSION_MM,
            };
            for (p, k) in scratch.iter().zip(keep.iter_mut()) {
                *k = residual(&shape, &th, p).abs() <= lim
                    && !shape.near_junction(p[0] - th[2], &th, jx);
                used += *k as usize;
            }
            if used < min_points {
                return Err(ParamError::FitFailed {
                    reason: format!("only {used} of {n} points agree with the tooth form"),
                });
            }
            if matches!(shape.kind, Kind::Buttress { .. }) {
                load_points = scratch
                    .iter()
                    .zip(&keep)
                    .filter(|(p, &k)| k && shape.on_load_flank(p[0] - th[2], &th))
                    .count();
                free[5] = load_points >= MIN_LOAD_FLANK_POINTS;
                let mut teeth: Vec<i64> = scratch
                    .iter()
                    .zip(&keep)
                    .filter(|(_, &k)| k)
                    .filter_map(|(p, _)| shape.stab_flank_tooth(p[0] - th[2], &th))
                    .collect();
                teeth.sort_unstable();
                teeth.dedup();
                stab_flanks = teeth.len();
                // One stab flank (and no load flank) gives a tooth position, not a spacing.
                free[3] = stab_flanks >= 2 || load_points >= MIN_LOAD_FLANK_POINTS;
                if !free[3] {
                    th[3] = p0;
                }
            }
        } else {
            let ss = res.iter().map(|r| r * r).sum::<f64>();
            rms = (ss / res.len() as f64).sqrt();
            cov = fit_covariance(&shape, scratch, &keep, &th, &jtj, &free).ok_or_else(|| {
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
    let (mut slope, mut u_slope) = (th[1], cov[(1, 1)].max(0.0).sqrt());
    if matches!(shape.kind, Kind::Round) {
        let keep_all: Vec<bool> = scratch
            .iter()
            .map(|p| residual(&shape, &th, p).abs() <= outlier_lim)
            .collect();
        if keep_all.iter().filter(|&&k| k).count() > used {
            if let Ok((t2, jtj2)) =
                levenberg_marquardt(&shape, scratch, &keep_all, th, form, &ALL_FREE)
            {
                if let Some(c2) = fit_covariance(&shape, scratch, &keep_all, &t2, &jtj2, &ALL_FREE)
                {
                    slope = t2[1];
                    u_slope = c2[(1, 1)].max(0.0).sqrt();
                }
            }
        }
    }

    // Per-tooth positions: shift of each tooth's form alone along z.
    let tooth_z = tooth_positions(&shape, scratch, &keep, &th, z_ref);

    let (crest_l, root_l) = shape.levels(form, &th);
    let crest_env = th[0] + crest_l;
    let root_env = th[0] + root_l;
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
            var_h += a * b * cov[(3 + i, 3 + j)];
        }
    }
    let (crest_f, root_f) = match shape.kind {
        Kind::Round => (
            form.truncation_for_radius(th[4]),
            form.truncation_for_radius(th[5]),
        ),
        Kind::Buttress { .. } => (0.0, 0.0),
    };
    // Crest apex nearest the reference.
    let z0 = th[2] - th[3] * (th[2] / th[3]).round();
    Ok(WallFit {
        z_ref_mm: z_ref,
        centre_radius_mm: th[0],
        slope,
        crest_z_mm: z_ref + z0,
        pitch_mm: th[3],
        crest_truncation_mm: crest_f,
        root_truncation_mm: root_f,
        thread_height_mm: root_env - crest_env,
        crest_envelope_mm: crest_env,
        root_envelope_mm: root_env,
        tooth_z_mm: tooth_z,
        rms_um: rms * 1e3,
        points_used: used,
        length_mm: length,
        u_pitch_mm: if free[3] {
            cov[(3, 3)].max(0.0).sqrt()
        } else {
            f64::INFINITY
        },
        u_slope,
        u_height_mm: var_h.max(0.0).sqrt(),
        load_flank_points: load_points,
        stab_flanks,
        crest_flat_fitted: free[5],
        pitch_fitted: free[3],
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
    free: &[bool; 6],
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
    let k = residual_correlation_factor(shape, pts, keep, th);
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
/// effective number of independent ones; at least 1.
fn residual_correlation_factor(shape: &Shape, pts: &[[f64; 2]], keep: &[bool], th: &Params) -> f64 {
    let mut zr: Vec<(f64, f64)> = Vec::with_capacity(pts.len());
    zr.extend(
        pts.iter()
            .zip(keep)
            .filter(|(_, &k)| k)
            .map(|(p, _)| (p[0], residual(shape, th, p))),
    );
    if zr.len() < 3 * RESIDUAL_CORRELATION_MAX_LAG {
        return 1.0;
    }
    zr.sort_by(|a, b| a.0.total_cmp(&b.0));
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

/// Damped Gauss-Newton on the six form parameters over the kept points, the parameters with
/// `free[k]` false held at their start values; returns the parameters and the (weighted)
/// normal matrix J^T J at the solution (zero rows and columns for the held parameters).
fn levenberg_marquardt(
    shape: &Shape,
    pts: &[[f64; 2]],
    keep: &[bool],
    mut th: Params,
    form: &ToothForm,
    free: &[bool; 6],
) -> Result<(Params, Matrix6<f64>), ParamError> {
    let cost = |th: &Params| -> f64 {
        pts.iter()
            .zip(keep)
            .filter(|(_, &k)| k)
            .map(|(p, _)| residual(shape, th, p).powi(2))
            .sum()
    };
    let normal = |th: &Params| {
        let mut jtj = Matrix6::<f64>::zeros();
        let mut jtr = Vector6::<f64>::zeros();
        for (p, _) in pts.iter().zip(keep).filter(|(_, &k)| k) {
            let g = shape.value_grad(p[0] - th[2], th[3], th[4], th[5]);
            let sw = shape.weight(g[1]).sqrt();
            let f0 = th[0] + th[1] * p[0] + g[0];
            let mut j = Vector6::new(1.0, p[0], -g[1], g[2], g[3], g[4]) * sw;
            for (jk, &f) in j.iter_mut().zip(free) {
                if !f {
                    *jk = 0.0;
                }
            }
            let r = (p[1] - f0) * sw;
            jtj += j * j.transpose();
            jtr += j * r;
        }
        (jtj, jtr)
    };
    let mut lambda = 1e-3;
    let mut c = cost(&th);
    'outer: for _ in 0..25 {
        let (jtj, jtr) = normal(&th);
        let mut improved = false;
        for _ in 0..8 {
            let mut a = jtj;
            for k in 0..6 {
                a[(k, k)] += lambda * jtj[(k, k)].max(1e-9);
                if !free[k] {
                    // A held parameter: its row and column are zero, its step is zero.
                    a[(k, k)] = 1.0;
                }
            }
            let Some(delta) = a.lu().solve(&jtr) else {
                lambda *= 10.0;
                continue;
            };
            let mut tn = th + delta;
            shape.clamp(&mut tn);
            let cn = cost(&tn);
            if cn <= c {
                let rel = (c - cn) / c.max(1e-30);
                th = tn;
                c = cn;
                lambda = (lambda * 0.3).max(1e-9);
                improved = true;
                if rel < 1e-9 || delta.norm() < 1e-9 {
                    break 'outer;
                }
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    if !th.iter().all(|v| v.is_finite()) || (th[3] / form.pitch_mm - 1.0).abs() > 0.2 {
        return Err(ParamError::FitFailed {
            reason: format!(
                "pitch {:.4} mm is implausible against nominal {:.4} mm",
                th[3], form.pitch_mm
            ),
        });
    }
    Ok((th, normal(&th).0))
}

/// Axial position of every tooth seen over most of its period, from a 1-parameter shift fit.
fn tooth_positions(
    shape: &Shape,
    pts: &[[f64; 2]],
    keep: &[bool],
    th: &Params,
    z_ref: f64,
) -> Vec<f64> {
    let p = th[3];
    // Group points by tooth index (a tooth = one period centred on its crest apex).
    let idx = |z: f64| ((z - th[2]) / p).round() as i64;
    let (mut lo, mut hi) = (i64::MAX, i64::MIN);
    for (q, _) in pts.iter().zip(keep).filter(|(_, &k)| k) {
        let i = idx(q[0]);
        lo = lo.min(i);
        hi = hi.max(i);
    }
    let mut out = Vec::new();
    if lo > hi {
        return out;
    }
    for t in lo..=hi {
        let centre = th[2] + t as f64 * p;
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
                let zeta = q[0] - th[2] - delta;
                let f = th[0] + th[1] * q[0] + shape.value(zeta, p, th[4], th[5]);
                let h = 1e-4;
                let d = -(shape.value(zeta + h, p, th[4], th[5])
                    - shape.value(zeta - h, p, th[4], th[5]))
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
        out.push(z_ref + centre + delta);
    }
    out
}

/// Parameters of one longitudinal section: two opposite walls about the middle meridian.
#[derive(Debug, Clone, PartialEq)]
pub struct SectionParams {
    /// The two prism faces (walls) of the section.
    pub faces: [u8; 2],
    /// Tilt of the middle meridian against the probe axis in the section plane, degrees.
    pub meridian_tilt_deg: f64,
    /// Mean pitch of the two walls, mm.
    pub pitch_mm: f64,
    /// Lead error per inch, mm (API: over 1 in of axial length).
    pub lead_error_per_inch_mm: f64,
    /// Teeth used for pitch (both walls).
    pub teeth: usize,
    /// Per-tooth pitch of both walls, mm.
    pub per_tooth_pitch_mm: Vec<f64>,
    /// Mean thread height of the two walls, mm.
    pub thread_height_mm: f64,
    /// Taper on diameter from the two meridians, mm/m.
    pub taper_mm_per_m: f64,
    /// Pitch diameter at the section's mid length, mm.
    pub pitch_diameter_mm: f64,
    /// The two wall fits, in the section's axis frame.
    pub walls: [WallFit; 2],
    /// Standard uncertainty of `pitch_mm` from the two wall fits, mm.
    pub u_pitch_mm: f64,
    /// Standard uncertainty of `thread_height_mm` from the two wall fits, mm.
    pub u_thread_height_mm: f64,
    /// Standard uncertainty of `taper_mm_per_m` from the two wall slopes, mm/m.
    pub u_taper_mm_per_m: f64,
}

/// Pitch of a section and its standard uncertainty from its two walls: their plain mean, a
/// wall that does not determine the pitch left out, infinite u when neither does. (Weighting
/// the buttress walls by 1/u^2 of their pitch was tried and not kept: over 10 placements it cut
/// the lead scatter by a quarter, but the single-frame pitch error rose from 1.5 to 2.1 um, a
/// wall with a wrong pitch can carry a small u; docs/measurement.md, Buttress.)
fn section_pitch(fa: &WallFit, fb: &WallFit) -> (f64, f64) {
    match (fa.pitch_fitted, fb.pitch_fitted) {
        (true, true) => (
            0.5 * (fa.pitch_mm + fb.pitch_mm),
            0.5 * fa.u_pitch_mm.hypot(fb.u_pitch_mm),
        ),
        (true, false) => (fa.pitch_mm, fa.u_pitch_mm),
        (false, true) => (fb.pitch_mm, fb.u_pitch_mm),
        (false, false) => (0.5 * (fa.pitch_mm + fb.pitch_mm), f64::INFINITY),
    }
}

/// Fits one section from its two walls given in the probe frame as (z, signed distance from the
/// probe axis along the section direction): wall A at +r, wall B at -r (both passed with r > 0).
///
/// The middle meridian (the pipe axis in this plane) runs at the mean of the two wall angles,
/// tau = (alpha_A - alpha_B) / 2. In the meridian's frame both generators make the angle
/// (alpha_A + alpha_B) / 2 with the axis, so the taper on diameter is 2 tan of it, whatever the
/// probe's tilt in the plane; pitch along the meridian is the probe-axis pitch times
/// (cos tau +- b sin tau) (exact for a straight generator, no refit needed).
pub fn fit_section(
    faces: [u8; 2],
    wall_a: &[[f64; 2]],
    wall_b: &[[f64; 2]],
    nominal: &ThreadNominal,
    scratch: &mut SectionScratch,
) -> Result<SectionParams, (u8, ParamError)> {
    let form = &nominal.form;
    let mut fa = fit_wall(wall_a, form, &mut scratch.fit).map_err(|e| (faces[0], e))?;
    let mut fb = fit_wall(wall_b, form, &mut scratch.fit).map_err(|e| (faces[1], e))?;
    let (al_a, al_b) = (fa.slope.atan(), fb.slope.atan());
    let tau = 0.5 * (al_a - al_b);
    let (s, c) = tau.sin_cos();
    let ka = c + fa.slope * s;
    let kb = c - fb.slope * s;
    let half = 0.5 * (al_a + al_b);
    for (f, k) in [(&mut fa, ka), (&mut fb, kb)] {
        f.pitch_mm *= k;
        for z in f.tooth_z_mm.iter_mut() {
            *z *= k;
        }
        // Envelopes measured perpendicular to the meridian rather than to the probe axis.
        let scale = f.slope.atan().cos() / (f.slope.atan() - tau).cos();
        f.thread_height_mm *= scale;
    }
    fa.slope = half.tan();
    fb.slope = half.tan();
    let mut per_tooth = fa.per_tooth_pitch_mm();
    per_tooth.extend(fb.per_tooth_pitch_mm());
    let teeth = fa.tooth_z_mm.len() + fb.tooth_z_mm.len();
    let (pitch, u_pitch) = section_pitch(&fa, &fb);
    let z_c = 0.5 * (fa.z_ref_mm + fb.z_ref_mm);
    let u_height = 0.5 * fa.u_height_mm.hypot(fb.u_height_mm);
    // taper = 2000 tan((alpha_A + alpha_B) / 2): d/d(slope) = 1000 sec^2(half) cos^2(alpha).
    let sec2 = 1.0 / half.cos().powi(2);
    let u_taper =
        1000.0 * sec2 * (fa.u_slope * al_a.cos().powi(2)).hypot(fb.u_slope * al_b.cos().powi(2));
    Ok(SectionParams {
        faces,
        u_pitch_mm: u_pitch,
        u_thread_height_mm: u_height,
        u_taper_mm_per_m: u_taper,
        meridian_tilt_deg: tau.to_degrees(),
        pitch_mm: pitch,
        lead_error_per_inch_mm: lead_error_per_inch(pitch, form.pitch_mm),
        teeth,
        per_tooth_pitch_mm: per_tooth,
        thread_height_mm: 0.5 * (fa.thread_height_mm + fb.thread_height_mm),
        taper_mm_per_m: (2.0 * half.tan() * 1000.0).abs(),
        pitch_diameter_mm: fa.pitch_line_mm(z_c) + fb.pitch_line_mm(z_c),
        walls: [fa, fb],
    })
}

/// Reusable buffers for [`fit_section`].
#[derive(Debug, Default)]
pub struct SectionScratch {
    fit: Vec<[f64; 2]>,
}

/// Lead error per inch (API: error of the axial length of one inch of threads), mm.
pub fn lead_error_per_inch(pitch_mm: f64, nominal_pitch_mm: f64) -> f64 {
    (pitch_mm / nominal_pitch_mm - 1.0) * 25.4
}

/// Pass/fail of one element with the margin to each tolerance limit.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ElementVerdict {
    /// Measured deviation from nominal (for lead: the lead error per inch itself).
    pub deviation: f64,
    /// Distance to the lower limit (positive = inside).
    pub margin_low: f64,
    /// Distance to the upper limit (positive = inside).
    pub margin_high: f64,
    /// True when inside both limits.
    pub pass: bool,
}

impl ElementVerdict {
    /// Judges a deviation against a tolerance band.
    pub fn judge(deviation: f64, tol: &Tolerance) -> ElementVerdict {
        let margin_low = deviation - tol.minus;
        let margin_high = tol.plus - deviation;
        ElementVerdict {
            deviation,
            margin_low,
            margin_high,
            pass: margin_low >= 0.0 && margin_high >= 0.0,
        }
    }
}

/// The verdict on the three elements.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Verdict {
    /// Lead error per inch against its tolerance, mm.
    pub lead: ElementVerdict,
    /// Thread height deviation against its tolerance, mm.
    pub height: ElementVerdict,
    /// Taper deviation against its tolerance, mm/m.
    pub taper: ElementVerdict,
    /// True when all three pass.
    pub pass: bool,
}

impl Verdict {
    /// Judges measured values against the nominal thread's tolerances.
    pub fn judge(
        nominal: &ThreadNominal,
        pitch_mm: f64,
        thread_height_mm: f64,
        taper_mm_per_m: f64,
    ) -> Verdict {
        let lead = ElementVerdict::judge(
            lead_error_per_inch(pitch_mm, nominal.form.pitch_mm),
            &nominal.lead_per_inch_tol_mm,
        );
        let height = ElementVerdict::judge(
            thread_height_mm - nominal.form.thread_height_mm(),
            &nominal.height_tol_mm,
        );
        let taper = ElementVerdict::judge(
            taper_mm_per_m - nominal.taper_mm_per_m,
            &nominal.taper_tol_mm_per_m,
        );
        Verdict {
            pass: lead.pass && height.pass && taper.pass,
            lead,
            height,
            taper,
        }
    }

    /// "pass" or "fail".
    pub fn as_str(&self) -> &'static str {
        if self.pass {
            "pass"
        } else {
            "fail"
        }
    }
}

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
    if est.is_empty() {
        return None;
    }
    let mut us: Vec<f64> = est.iter().map(|e| e.1).collect();
    let u_floor = u_floor.max(median_of(&mut us));
    let var = |u: f64| u.max(u_floor).max(1e-15).powi(2);
    let wmean = |tau2: f64| {
        let sw: f64 = est.iter().map(|e| 1.0 / (var(e.1) + tau2)).sum();
        let m = est.iter().map(|e| e.0 / (var(e.1) + tau2)).sum::<f64>() / sw;
        (m, sw)
    };
    let n = est.len() as f64;
    let (m0, sw) = wmean(0.0);
    let (spread, tau2) = if est.len() > 1 {
        let m = est.iter().map(|e| e.0).sum::<f64>() / n;
        let sd = (est.iter().map(|e| (e.0 - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        let q = est
            .iter()
            .map(|e| (e.0 - m0).powi(2) / var(e.1))
            .sum::<f64>();
        let sw2: f64 = est.iter().map(|e| 1.0 / var(e.1).powi(2)).sum();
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
        combine_weighted(&sections.iter().map(|s| f(s)).collect::<Vec<_>>(), floor)
    };
    // Sections whose walls did not determine the pitch (infinite u) are left out of it.
    let pitch = combine_weighted(
        &sections
            .iter()
            .map(|s| (s.pitch_mm, s.u_pitch_mm))
            .filter(|e| e.1.is_finite())
            .collect::<Vec<_>>(),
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
            let med = median_of(&mut v);
            let mut dev: Vec<f64> = v.iter().map(|x| (x - med).abs()).collect();
            let mad = 1.4826 * median_of(&mut dev);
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

/// Median (sorts `v`); 0 for an empty slice.
fn median_of(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    /// A wall sampled from the form itself with given true parameters and radial noise.
    fn wall(
        nom: &ThreadNominal,
        p: f64,
        fc: f64,
        fr: f64,
        slope: f64,
        noise_mm: f64,
        seed: u64,
    ) -> Vec<[f64; 2]> {
        let form = ToothForm {
            crest_truncation_mm: fc,
            root_truncation_mm: fr,
            ..nom.form
        };
        let sh = Shape::new(&form);
        let rc = form.radius_for_truncation(fc);
        let rr = form.radius_for_truncation(fr);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let nd = Normal::new(0.0, noise_mm).unwrap();
        (0..400)
            .map(|i| {
                let z = 3.0 + 12.0 * i as f64 / 400.0 + rng.gen_range(-0.005..0.005);
                let r = 35.0 + slope * z + sh.value(z - 0.7, p, rc, rr) + nd.sample(&mut rng);
                [z, r]
            })
            .collect()
    }

    #[test]
    fn wall_fit_recovers_form_parameters() {
        let nom = ThreadNominal::api_round(10);
        let f = nom.form;
        let pts = wall(
            &nom,
            2.55,
            f.crest_truncation_mm + 0.05,
            f.root_truncation_mm,
            0.03125,
            0.002,
            1,
        );
        let fit = fit_wall(&pts, &f, &mut Vec::new()).unwrap();
        let true_h = 2.55 / (2.0 * 30f64.to_radians().tan())
            - f.crest_truncation_mm
            - 0.05
            - f.root_truncation_mm;
        assert!((fit.pitch_mm - 2.55).abs() < 2e-4, "pitch {}", fit.pitch_mm);
        assert!(
            (fit.thread_height_mm - true_h).abs() < 1e-3,
            "h {} vs {}",
            fit.thread_height_mm,
            true_h
        );
        assert!((fit.slope - 0.03125).abs() < 5e-5, "slope {}", fit.slope);
        assert!(fit.tooth_z_mm.len() >= 3);
        for pt in fit.per_tooth_pitch_mm() {
            assert!((pt - 2.55).abs() < 0.003, "tooth pitch {pt}");
        }
    }

    #[test]
    fn section_taper_cancels_tilt() {
        let nom = ThreadNominal::api_round(8);
        let f = nom.form;
        // Wall A and B with half-taper 0.03125 each, tilted by 0.3 deg in the section plane.
        let tilt = 0.3f64.to_radians().tan();
        let mut a = wall(
            &nom,
            f.pitch_mm,
            f.crest_truncation_mm,
            f.root_truncation_mm,
            0.03125,
            0.001,
            2,
        );
        let mut b = wall(
            &nom,
            f.pitch_mm,
            f.crest_truncation_mm,
            f.root_truncation_mm,
            0.03125,
            0.001,
            3,
        );
        for p in a.iter_mut() {
            p[1] += tilt * p[0];
        }
        for p in b.iter_mut() {
            p[1] -= tilt * p[0];
        }
        let s = fit_section([0, 2], &a, &b, &nom, &mut SectionScratch::default()).unwrap();
        assert!(
            (s.taper_mm_per_m - 62.5).abs() < 0.2,
            "taper {}",
            s.taper_mm_per_m
        );
        assert!(
            (s.meridian_tilt_deg - 0.3).abs() < 0.01,
            "tilt {}",
            s.meridian_tilt_deg
        );
        assert!((s.thread_height_mm - f.thread_height_mm()).abs() < 1e-3);
        assert!(s.lead_error_per_inch_mm.abs() < 0.005);
    }

    #[test]
    fn verdict_flags_each_deliberate_error() {
        let nom = ThreadNominal::api_round(10);
        let h = nom.form.thread_height_mm();
        let p = nom.form.pitch_mm;
        assert!(Verdict::judge(&nom, p, h, 62.5).pass);
        let lead = Verdict::judge(&nom, p * (1.0 + 0.10 / 25.4), h, 62.5);
        assert!(!lead.lead.pass && lead.height.pass && lead.taper.pass);
        assert!(!Verdict::judge(&nom, p, h, 70.5).taper.pass);
        let v = Verdict::judge(&nom, p, h - 0.15, 62.5);
        assert!(!v.height.pass && (v.height.margin_low + 0.15 - 0.1016).abs() < 1e-9);
    }

    /// Buttress wall sampled from the twin's own surface (`thread::spec`), with a lead error.
    #[test]
    fn wall_fit_recovers_buttress_from_the_twin_section() {
        use crate::thread::spec::{InternalThread, PipeSize, ThreadErrors, ThreadForm};
        let nom = ThreadNominal::from_spec(ThreadForm::Buttress.spec());
        for lead in [0.0, 0.10] {
            let t = InternalThread::new(
                ThreadForm::Buttress,
                PipeSize::Tubing2_7_8,
                ThreadErrors {
                    lead_error_mm_per_in: lead,
                    height_error_mm: -0.05,
                    ..Default::default()
                },
            )
            .expect("thread");
            let mut rng = ChaCha8Rng::seed_from_u64(5);
            let nd = Normal::new(0.0, 0.002).expect("sigma");
            // 11 mm of wall, the load flank facing -z as in a probe looking into the box.
            let pts: Vec<[f64; 2]> = (0..1200)
                .map(|i| {
                    let z = 20.0 + 11.0 * i as f64 / 1200.0;
                    [-z, t.wall_radius_mm(z, 0.0) + nd.sample(&mut rng)]
                })
                .collect();
            let fit = fit_wall(&pts, &nom.form, &mut Vec::new()).expect("fit");
            assert!(
                (fit.pitch_mm - t.pitch_mm()).abs() < 5e-4,
                "lead {lead}: pitch {} vs {}",
                fit.pitch_mm,
                t.pitch_mm()
            );
            assert!(
                (fit.thread_height_mm - t.thread_height_mm()).abs() < 1e-3,
                "lead {lead}: height {} vs {}",
                fit.thread_height_mm,
                t.thread_height_mm()
            );
            assert!((fit.slope - 0.03125).abs() < 2e-4, "slope {}", fit.slope);
        }
    }

    /// A buttress wall without its load flank (hidden from one view on the rig): the crest
    /// flat width is not seen, so it is held, and the pitch and height still carry a nonzero
    /// uncertainty that covers their error.
    #[test]
    fn buttress_wall_without_load_flank_reports_nonzero_uncertainty() {
        use crate::thread::spec::{InternalThread, PipeSize, ThreadErrors, ThreadForm};
        let nom = ThreadNominal::from_spec(ThreadForm::Buttress.spec());
        let t = InternalThread::new(
            ThreadForm::Buttress,
            PipeSize::Tubing2_7_8,
            ThreadErrors::default(),
        )
        .expect("thread");
        let (mut sq, mut n) = (0.0, 0);
        for seed in 0..8 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let nd = Normal::new(0.0, 0.002).expect("sigma");
            let z0 = 20.0 + 0.6 * seed as f64;
            let r = |z: f64| t.wall_radius_mm(z, 0.0);
            let mut with_load = Vec::new();
            let mut without = Vec::new();
            for i in 0..1200 {
                let z = z0 + 11.0 * i as f64 / 1200.0;
                let q = [-z, r(z) + nd.sample(&mut rng)];
                with_load.push(q);
                // The load flank is the near-radial piece (dr/dz = 19; the stab flank 5.7).
                if ((r(z + 1e-4) - r(z - 1e-4)) / 2e-4).abs() < 10.0 {
                    without.push(q);
                }
            }
            let full = fit_wall(&with_load, &nom.form, &mut Vec::new()).expect("fit");
            assert!(full.crest_flat_fitted, "seed {seed}: {full:?}");
            let fit = fit_wall(&without, &nom.form, &mut Vec::new()).expect("fit");
            assert_eq!(fit.load_flank_points, 0, "seed {seed}");
            assert!(!fit.crest_flat_fitted, "seed {seed}");
            for w in [&full, &fit] {
                assert!(
                    w.u_pitch_mm > 1e-5 && w.u_pitch_mm < 0.01 && w.u_height_mm > 1e-5,
                    "seed {seed}: u pitch {} height {}",
                    w.u_pitch_mm,
                    w.u_height_mm
                );
            }
            let e = fit.pitch_mm - t.pitch_mm();
            assert!(e.abs() < 5e-4, "seed {seed}: pitch error {e}");
            sq += (e / fit.u_pitch_mm).powi(2);
            n += 1;
        }
        // The stated u covers the error (here about 5x the error: 0.6 um against 0.1 um).
        let z = (sq / n as f64).sqrt();
        assert!(z < 2.0, "pitch error / u RMS {z}");
    }

    #[test]
    fn combination_evens_out_unexplained_scatter_and_rejects_outliers() {
        // Consistent estimates: inverse-variance mean, u = sqrt(1/sum w).
        let c = combine_weighted(&[(1.0, 0.1), (1.02, 0.1), (0.99, 0.2)], 0.0).expect("c");
        let w = [100.0, 100.0, 25.0];
        let m = (w[0] * 1.0 + w[1] * 1.02 + w[2] * 0.99) / 225.0;
        assert!((c.value - m).abs() < 1e-12 && (c.u - (1.0f64 / 225.0).sqrt()).abs() < 1e-12);
        assert_eq!(c.tau, 0.0);
        // Scatter far beyond the stated uncertainties: tau > 0 and the weights even out.
        let e = [(1.0, 0.001), (2.0, 0.01), (3.0, 0.01)];
        let c = combine_weighted(&e, 0.0).expect("c");
        assert!(c.tau > 0.5 && (c.value - 2.0).abs() < 0.1, "{c:?}");
        // A frame far off in height is rejected with a reason naming it.
        let nom = ThreadNominal::api_round(10);
        let h = nom.form.thread_height_mm();
        let frame = |dh: f64| {
            let p = nom.form.pitch_mm;
            Some(ThreadParams {
                pitch_mm: p,
                lead_error_per_inch_mm: 0.0,
                teeth: 8,
                thread_height_mm: h + dh,
                taper_mm_per_m: 62.5 + dh,
                u_pitch_mm: 0.001,
                u_thread_height_mm: 0.002,
                u_taper_mm_per_m: 0.5,
                verdict: Verdict::judge(&nom, p, h + dh, 62.5),
            })
        };
        let res = vec![
            frame(0.001),
            frame(-0.001),
            None,
            frame(0.0),
            frame(0.002),
            frame(0.08),
        ];
        let s = combine_frames(&res, &nom).expect("combined");
        assert_eq!((s.frames, s.measured, s.used), (6, 5, 4));
        assert_eq!(s.rejected.len(), 1);
        assert_eq!(s.rejected[0].index, 5);
        assert!(
            s.rejected[0].reason.contains("thread height"),
            "{}",
            s.rejected[0].reason
        );
        assert!((s.thread_height.value - (h + 0.0005)).abs() < 1e-9);
    }

    #[test]
    fn too_short_wall_is_refused() {
        let nom = ThreadNominal::api_round(10);
        let pts: Vec<[f64; 2]> = (0..50).map(|i| [i as f64 * 0.01, 35.0]).collect();
        assert!(matches!(
            fit_wall(&pts, &nom.form, &mut Vec::new()),
            Err(ParamError::TooFewPoints { .. })
        ));
    }
}
