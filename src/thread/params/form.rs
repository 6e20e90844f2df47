//! The tooth form: the nominal thread (form, taper, tolerances) and the model of one tooth
//! profile the wall fit uses (round: flanks with tangent crest and root arcs; buttress: flat
//! crest and root, unequal flanks), with the named indices of its six parameters.

use nalgebra::Vector6;

/// Index of the sharp-V centre line radius m at the wall's reference z in [`Params`].
pub(super) const P_CENTRE: usize = 0;
/// Index of the generator slope b (dr/dz).
pub(super) const P_SLOPE: usize = 1;
/// Index of the crest phase z0 (axial offset of a crest apex).
pub(super) const P_PHASE: usize = 2;
/// Index of the tooth spacing p (pitch).
pub(super) const P_PITCH: usize = 3;
/// Index of the first form parameter: round, the crest arc radius; buttress, the height.
pub(super) const P_FORM_A: usize = 4;
/// Index of the second form parameter: round, the root arc radius; buttress, the crest flat
/// width.
pub(super) const P_FORM_B: usize = 5;
/// Number of parameters of the wall model.
pub(super) const N_PARAMS: usize = 6;

/// Parameter vector of the wall model, indexed by `P_CENTRE` .. `P_FORM_B`.
pub(super) type Params = Vector6<f64>;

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
    pub(super) fn radius_for_truncation(&self, f: f64) -> f64 {
        let s = self.flank_half_angle_deg.to_radians().sin();
        f / (1.0 / s - 1.0)
    }

    /// Truncation of an arc of radius `rho` tangent to both flanks.
    pub(super) fn truncation_for_radius(&self, rho: f64) -> f64 {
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
    /// Tolerance of the cumulative lead error over the full-crest length, mm.
    pub lead_cumulative_tol_mm: Tolerance,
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
            lead_cumulative_tol_mm: Tolerance {
                minus: -t.lead_cumulative_mm,
                plus: t.lead_cumulative_mm,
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
            lead_cumulative_tol_mm: Tolerance {
                minus: -0.006 * inch,
                plus: 0.006 * inch,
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

/// Section kind inside the model, with its constants.
#[derive(Clone, Copy)]
pub(super) enum Kind {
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
pub(super) struct Shape {
    pub(super) p_form: f64,
    pub(super) half_h: f64,
    pub(super) cot_psi: f64,
    pub(super) sin_psi: f64,
    pub(super) cos_psi: f64,
    pub(super) kind: Kind,
}

impl Shape {
    pub(super) fn new(form: &ToothForm) -> Shape {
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
    pub(super) fn mirrored(&self) -> Shape {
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
    pub(super) fn start(&self, form: &ToothForm) -> (f64, f64) {
        match self.kind {
            Kind::Round => (
                form.radius_for_truncation(form.crest_truncation_mm),
                form.radius_for_truncation(form.root_truncation_mm),
            ),
            Kind::Buttress { .. } => (form.thread_height_mm(), form.crest_flat_mm()),
        }
    }

    /// Keeps the form parameters of `th` physical.
    pub(super) fn clamp(&self, th: &mut Params) {
        match self.kind {
            Kind::Round => {
                let rmax = 0.24 * self.p_form / self.cos_psi;
                th[P_FORM_A] = th[P_FORM_A].clamp(0.0, rmax);
                th[P_FORM_B] = th[P_FORM_B].clamp(0.0, rmax);
            }
            Kind::Buttress { tl, ts, .. } => {
                th[P_FORM_A] = th[P_FORM_A].clamp(0.1, 0.5 * self.p_form);
                th[P_FORM_B] =
                    th[P_FORM_B].clamp(0.0, (th[P_PITCH] - th[P_FORM_A] * (tl + ts)).max(0.0));
            }
        }
    }

    /// Crest and root levels of the fitted form relative to the centre line m, mm.
    pub(super) fn levels(&self, form: &ToothForm, th: &Params) -> (f64, f64) {
        match self.kind {
            Kind::Round => {
                let half_h = self.half_h * th[P_PITCH] / self.p_form;
                (
                    -half_h + form.truncation_for_radius(th[P_FORM_A]),
                    half_h - form.truncation_for_radius(th[P_FORM_B]),
                )
            }
            Kind::Buttress { .. } => (-0.5 * th[P_FORM_A], 0.5 * th[P_FORM_A]),
        }
    }

    /// True where the point at `zeta` from a crest lies within `jx` of a junction of the
    /// section's pieces (where the extractor's smoothing rounds the profile).
    pub(super) fn near_junction(&self, zeta: f64, th: &Params, jx: f64) -> bool {
        let p = th[P_PITCH];
        match self.kind {
            Kind::Round => {
                let a = (zeta - p * (zeta / p).round()).abs();
                let ac = th[P_FORM_A] * self.cos_psi;
                let ar = 0.5 * p - th[P_FORM_B] * self.cos_psi;
                (a - ac).abs() < jx || (a - ar).abs() < jx
            }
            Kind::Buttress { tl, ts, mirror } => {
                let (h, cw) = (th[P_FORM_A], th[P_FORM_B]);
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
    pub(super) fn stab_flank_tooth(&self, zeta: f64, th: &Params) -> Option<i64> {
        match self.kind {
            Kind::Round => None,
            Kind::Buttress { ts, mirror, .. } => {
                let (p, h, cw) = (th[P_PITCH], th[P_FORM_A], th[P_FORM_B]);
                let z = if mirror { -zeta } else { zeta };
                let u = z + 0.5 * cw;
                let k = (u / p).floor();
                (u - k * p > p - h * ts).then_some(k as i64)
            }
        }
    }

    /// True where the point at `zeta` from a crest lies on a buttress load flank (never for
    /// round forms).
    pub(super) fn on_load_flank(&self, zeta: f64, th: &Params) -> bool {
        match self.kind {
            Kind::Round => false,
            Kind::Buttress { tl, mirror, .. } => {
                let (p, h, cw) = (th[P_PITCH], th[P_FORM_A], th[P_FORM_B]);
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
    pub(super) fn weight(&self, slope: f64) -> f64 {
        match self.kind {
            Kind::Round => 1.0,
            Kind::Buttress { .. } => 1.0 / (1.0 + slope * slope),
        }
    }

    /// Tooth profile relative to the centre line at axial offset `zeta` from a crest, for
    /// tooth spacing `p_space` and form parameters (q4, q5).
    #[inline]
    pub(super) fn value(&self, zeta: f64, p_space: f64, q4: f64, q5: f64) -> f64 {
        match self.kind {
            Kind::Round => self.round_value(zeta, p_space, q4, q5),
            Kind::Buttress { .. } => self.value_grad(zeta, p_space, q4, q5)[0],
        }
    }

    /// [`Shape::value`] and its derivatives by (zeta, p_space, q4, q5).
    #[inline]
    pub(super) fn value_grad(&self, zeta: f64, p: f64, q4: f64, q5: f64) -> [f64; 5] {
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
