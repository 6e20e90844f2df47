//! API Spec 5B thread forms and tolerances as data, and the internal (box) thread surface
//! with optional deliberate errors (lead, taper, height, a dent).
//!
//! Every figure lives in [`SPEC_TABLE`] and carries its source: **[S]** stated by a public
//! source, **[U]** derived or recalled and not confirmed from the standard
//! (see `../shared/reference/api-threads.md`). Correct a [U] figure there, in one place.

use super::connection_form::{BoxGeometry, ConnectionErrors, ConnectionWall};
use serde::{Deserialize, Serialize};

/// Millimetres per inch.
pub const MM_PER_IN: f64 = 25.4;

/// Errors of thread specifications and thread surfaces.
#[derive(Debug, thiserror::Error)]
pub enum ThreadSpecError {
    /// The thread form name is not known.
    #[error("unknown thread form `{0}`: expected one of api-10rd, api-8rd, buttress")]
    UnknownForm(String),
    /// A deliberate error makes the tooth form impossible.
    #[error("thread {form}: {what} = {value} is impossible: expected {expected}")]
    Impossible {
        /// Thread form name.
        form: String,
        /// Which parameter.
        what: String,
        /// Value given.
        value: f64,
        /// The allowed range, in words.
        expected: String,
    },
}

/// The thread forms of API Spec 5B that the project handles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum ThreadForm {
    /// 10-round tubing thread (10 TPI, NUE).
    #[serde(rename = "api-10rd")]
    Api10Rd,
    /// 8-round thread (8 TPI, EUE tubing, casing).
    #[serde(rename = "api-8rd")]
    Api8Rd,
    /// Buttress casing thread (5 TPI).
    #[serde(rename = "buttress")]
    Buttress,
}

impl ThreadForm {
    /// Parses `api-10rd`, `api-8rd` or `buttress`.
    pub fn parse(name: &str) -> Result<ThreadForm, ThreadSpecError> {
        match name {
            "api-10rd" => Ok(ThreadForm::Api10Rd),
            "api-8rd" => Ok(ThreadForm::Api8Rd),
            "buttress" => Ok(ThreadForm::Buttress),
            other => Err(ThreadSpecError::UnknownForm(other.to_string())),
        }
    }

    /// The form's name as used on the command line and in captures.
    pub fn name(self) -> &'static str {
        match self {
            ThreadForm::Api10Rd => "api-10rd",
            ThreadForm::Api8Rd => "api-8rd",
            ThreadForm::Buttress => "buttress",
        }
    }

    /// The form's figures from [`SPEC_TABLE`].
    pub fn spec(self) -> &'static ThreadSpec {
        match self {
            ThreadForm::Api10Rd => &SPEC_TABLE[0],
            ThreadForm::Api8Rd => &SPEC_TABLE[1],
            ThreadForm::Buttress => &SPEC_TABLE[2],
        }
    }
}

/// Shape of the tooth section.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ToothShape {
    /// Symmetric V with circular-arc crest and root (round threads).
    Round {
        /// Crest truncation from the sharp V, mm; also the crest arc radius.
        crest_truncation_mm: f64,
        /// Root truncation from the sharp V, mm; also the root arc radius.
        root_truncation_mm: f64,
    },
    /// Asymmetric trapezoid with flat crest and root (buttress).
    Buttress {
        /// Load flank angle from the radial direction, degrees.
        load_flank_deg: f64,
        /// Stab flank angle from the radial direction, degrees.
        stab_flank_deg: f64,
    },
}

/// Tolerances of one thread form.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tolerances {
    /// Lead per inch: +/- this, mm.
    pub lead_per_in_mm: f64,
    /// Cumulative lead: +/- this, mm.
    pub lead_cumulative_mm: f64,
    /// Taper on diameter, upper deviation, mm/m.
    pub taper_plus_mm_per_m: f64,
    /// Taper on diameter, lower deviation (positive number), mm/m.
    pub taper_minus_mm_per_m: f64,
    /// Thread height, upper deviation, mm.
    pub height_plus_mm: f64,
    /// Thread height, lower deviation (positive number), mm.
    pub height_minus_mm: f64,
}

/// One API thread form: nominal figures and tolerances.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThreadSpec {
    /// Which form.
    pub form: ThreadForm,
    /// Threads per inch.
    pub tpi: f64,
    /// Pitch (lead of a single-start thread), mm.
    pub pitch_mm: f64,
    /// Thread height h_s, crest to root, mm.
    pub thread_height_mm: f64,
    /// Included flank angle, degrees (sum of both flank angles).
    pub included_angle_deg: f64,
    /// Tooth section shape.
    pub shape: ToothShape,
    /// Taper on diameter, mm/m.
    pub taper_mm_per_m: f64,
    /// Tolerances.
    pub tolerances: Tolerances,
}

const fn inch(x: f64) -> f64 {
    x * MM_PER_IN
}

/// All thread figures of the project, in one table (sources in the comments).
pub const SPEC_TABLE: [ThreadSpec; 3] = [
    ThreadSpec {
        form: ThreadForm::Api10Rd,
        tpi: 10.0,                      // [S]
        pitch_mm: inch(0.100),          // [S] 2.540 mm
        thread_height_mm: inch(0.0556), // [S] 1.412 mm (= 0.626 p - 0.007 in [U])
        included_angle_deg: 60.0,       // [S]
        shape: ToothShape::Round {
            crest_truncation_mm: inch(0.120 * 0.100 + 0.005), // [U] 0.120 p + 0.005 in
            root_truncation_mm: inch(0.120 * 0.100 + 0.002),  // [U] 0.120 p + 0.002 in
        },
        taper_mm_per_m: 62.5, // [S] 1:16 on diameter
        tolerances: ROUND_TOLERANCES,
    },
    ThreadSpec {
        form: ThreadForm::Api8Rd,
        tpi: 8.0,                        // [S]
        pitch_mm: inch(0.125),           // [S] 3.175 mm
        thread_height_mm: inch(0.07125), // [S] 1.810 mm
        included_angle_deg: 60.0,        // [S]
        shape: ToothShape::Round {
            crest_truncation_mm: inch(0.120 * 0.125 + 0.005), // [U]
            root_truncation_mm: inch(0.120 * 0.125 + 0.002),  // [U]
        },
        taper_mm_per_m: 62.5, // [S]
        tolerances: ROUND_TOLERANCES,
    },
    ThreadSpec {
        form: ThreadForm::Buttress,
        tpi: 5.0,                      // [S]
        pitch_mm: inch(0.200),         // [S] 5.080 mm
        thread_height_mm: inch(0.062), // [S] 1.575 mm
        included_angle_deg: 13.0,      // [U] 3 + 10 deg
        shape: ToothShape::Buttress {
            load_flank_deg: 3.0,  // [U]
            stab_flank_deg: 10.0, // [U]
        },
        taper_mm_per_m: 62.5, // [S] 1:16 up to 13-3/8 in
        tolerances: Tolerances {
            lead_per_in_mm: inch(0.003),     // [S]
            lead_cumulative_mm: inch(0.004), // [U]
            taper_plus_mm_per_m: 3.5,        // [U] +0.0035 in/in
            taper_minus_mm_per_m: 1.5,       // [U] -0.0015 in/in
            height_plus_mm: inch(0.001),     // [U]
            height_minus_mm: inch(0.001),    // [U]
        },
    },
];

const ROUND_TOLERANCES: Tolerances = Tolerances {
    lead_per_in_mm: inch(0.003),     // [S] API 5B 14th ed. errata, Table 2
    lead_cumulative_mm: inch(0.006), // [U]
    taper_plus_mm_per_m: 5.2,        // [U] +0.0052 in/in
    taper_minus_mm_per_m: 2.6,       // [U] -0.0026 in/in
    height_plus_mm: inch(0.002),     // [U] +0.05 mm
    height_minus_mm: inch(0.004),    // [U] -0.10 mm
};

/// Pipe sizes the probe is designed for: box crest (minor) diameter at the box face.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum PipeSize {
    /// 2-7/8 in tubing box (about 70 mm bore where the probe looks).
    #[serde(rename = "2-7/8")]
    Tubing2_7_8,
    /// 3-1/2 in tubing box (about 86 mm bore).
    #[serde(rename = "3-1/2")]
    Tubing3_1_2,
}

impl PipeSize {
    /// Crest (minor) diameter of the box thread at the box face, mm.
    /// [U] chosen so the bore is 70 / 86 mm 30 mm inside the box, as in the probe design notes.
    pub fn crest_diameter_at_face_mm(self) -> f64 {
        match self {
            PipeSize::Tubing2_7_8 => 70.0 + 30.0 * 0.0625,
            PipeSize::Tubing3_1_2 => 86.0 + 30.0 * 0.0625,
        }
    }
}

/// A local dent in the wall: a Gaussian bump pushing the surface towards the axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Dent {
    /// Axial position of the dent centre from the box face, mm.
    pub axial_mm: f64,
    /// Azimuth of the dent centre in the pipe frame, degrees.
    pub azimuth_deg: f64,
    /// Depth at the centre (radial, towards the axis), mm.
    pub depth_mm: f64,
    /// 1-sigma radius of the Gaussian, mm (along the wall).
    pub radius_mm: f64,
}

/// Deliberate thread errors rendered into the surface.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ThreadErrors {
    /// Lead error, mm per inch of thread (API's lead-per-inch figure).
    pub lead_error_mm_per_in: f64,
    /// Taper error on diameter, mm/m.
    pub taper_error_mm_per_m: f64,
    /// Thread height error, mm (the root is cut deeper or shallower; flanks keep their angle).
    pub height_error_mm: f64,
    /// An optional dent.
    pub dent: Option<Dent>,
}

/// The internal (box) thread as a tapered helical surface of revolution.
///
/// Pipe frame: Z along the pipe axis from the box face (z = 0) into the pipe, X and Y across;
/// azimuth phi about Z from +X. The wall radius is
/// `r(z, phi) = r_crest(z) + f(u) - dent(z, phi)` with `r_crest(z) = r_crest(0) - taper/2 * z`
/// and the helical phase `u = z - lead * phi / (2 pi)` (a right-hand single-start helix),
/// f being the tooth section (0 at the crest, h_s at the root).
#[derive(Debug, Clone, PartialEq)]
pub struct InternalThread {
    /// Nominal form.
    pub spec: ThreadSpec,
    /// Deliberate errors.
    pub errors: ThreadErrors,
    /// Crest radius at the box face, mm.
    pub crest_radius_at_face_mm: f64,
    /// Axial length of the threaded section from the box face, mm.
    pub length_mm: f64,
    pitch_mm: f64,
    height_mm: f64,
    half_taper: f64,
    profile: Profile,
    max_slope: f64,
    connection: Option<Box<ConnectionWall>>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Profile {
    Round {
        rc: f64,
        rr: f64,
        xc: f64,
        xr: f64,
        height: f64,
        half_pitch: f64,
    },
    Buttress {
        height: f64,
        crest_w: f64,
        load_w: f64,
        root_w: f64,
        pitch: f64,
    },
}

impl InternalThread {
    /// Builds the surface of `form` in a pipe of `pipe` size with `errors`.
    pub fn new(
        form: ThreadForm,
        pipe: PipeSize,
        errors: ThreadErrors,
    ) -> Result<InternalThread, ThreadSpecError> {
        let spec = *form.spec();
        let pitch = spec.pitch_mm * (1.0 + errors.lead_error_mm_per_in / MM_PER_IN);
        let height = spec.thread_height_mm + errors.height_error_mm;
        let impossible = |what: &str, value: f64, expected: &str| ThreadSpecError::Impossible {
            form: form.name().into(),
            what: what.into(),
            value,
            expected: expected.into(),
        };
        if errors.lead_error_mm_per_in.is_nan() || errors.lead_error_mm_per_in.abs() > 2.0 {
            return Err(impossible(
                "lead error (mm/in)",
                errors.lead_error_mm_per_in,
                "-2 to 2",
            ));
        }
        if errors.taper_error_mm_per_m.is_nan() || errors.taper_error_mm_per_m.abs() > 100.0 {
            return Err(impossible(
                "taper error (mm/m)",
                errors.taper_error_mm_per_m,
                "-100 to 100",
            ));
        }
        let profile = match spec.shape {
            ToothShape::Round {
                crest_truncation_mm,
                root_truncation_mm,
            } => {
                // Sharp V scaled with the pitch: flank slope dr/dz = 1/tan(30 deg).
                let scale = pitch / spec.pitch_mm;
                let rc = crest_truncation_mm * scale;
                let big_h = 0.5 * pitch / (30f64).to_radians().tan();
                let rr = big_h - rc - height;
                if !(rr > 0.02 && height.is_finite()) {
                    return Err(impossible(
                        "height error (mm)",
                        errors.height_error_mm,
                        &format!(
                            "a root truncation above 0.02 mm (height below {:.3} mm)",
                            big_h - rc - 0.02
                        ),
                    ));
                }
                let _ = root_truncation_mm; // nominal value: rr equals it when height_error = 0
                let half = (30f64).to_radians();
                Profile::Round {
                    rc,
                    rr,
                    xc: rc * half.cos(),
                    xr: rr * half.cos(),
                    height,
                    half_pitch: 0.5 * pitch,
                }
            }
            ToothShape::Buttress {
                load_flank_deg,
                stab_flank_deg,
            } => {
                if !(height > 0.1 && height < 0.5 * pitch) {
                    return Err(impossible(
                        "height error (mm)",
                        errors.height_error_mm,
                        "a thread height between 0.1 mm and half the pitch",
                    ));
                }
                let load_w = height * load_flank_deg.to_radians().tan();
                let stab_w = height * stab_flank_deg.to_radians().tan();
                // [U] crest and root flats of equal width.
                let flat = 0.5 * (pitch - load_w - stab_w);
                Profile::Buttress {
                    height,
                    crest_w: flat,
                    load_w,
                    root_w: flat,
                    pitch,
                }
            }
        };
        let mut t = InternalThread {
            spec,
            errors,
            crest_radius_at_face_mm: 0.5 * pipe.crest_diameter_at_face_mm(),
            length_mm: 120.0,
            pitch_mm: pitch,
            height_mm: height,
            half_taper: 0.5 * (spec.taper_mm_per_m + errors.taper_error_mm_per_m) * 1e-3,
            profile,
            max_slope: 0.0,
            connection: None,
        };
        t.max_slope = t.profile_max_slope();
        if let Some(d) = errors.dent {
            if !(d.radius_mm > 0.05 && d.depth_mm.abs() < 2.0) {
                return Err(impossible(
                    "dent radius (mm)",
                    d.radius_mm,
                    "a radius above 0.05 mm and a depth below 2 mm",
                ));
            }
        }
        Ok(t)
    }

    /// The same thread as the whole threaded length of a box: counterbore, full-crest
    /// threads, run-out and plain bore of `geometry`, with `errors` along the length
    /// (see [`super::connection_form`]). Its length becomes the box's modelled length.
    pub fn with_connection(
        mut self,
        geometry: BoxGeometry,
        errors: ConnectionErrors,
    ) -> Result<InternalThread, ThreadSpecError> {
        let c = ConnectionWall::new(&self, geometry, errors)?;
        self.length_mm = c.length_mm();
        self.connection = Some(Box::new(c));
        Ok(self)
    }

    /// The connection (box geometry and errors along the length), if this is a whole box.
    pub fn connection_wall(&self) -> Option<&ConnectionWall> {
        self.connection.as_deref()
    }

    /// Crest radius of the uniform cone (taper and taper error only) at z, mm.
    pub fn base_crest_radius_mm(&self, z_mm: f64) -> f64 {
        self.crest_radius_at_face_mm - self.half_taper * z_mm
    }

    /// Depth of the pitch line below the crest, mm: where the tooth and the groove are equally
    /// wide (round: half the sharp-V height less the crest truncation; buttress: half the
    /// height, [U]).
    pub fn pitch_line_depth_mm(&self) -> f64 {
        match self.profile {
            Profile::Round { rc, half_pitch, .. } => {
                0.5 * half_pitch / (30f64).to_radians().tan() - rc
            }
            Profile::Buttress { height, .. } => 0.5 * height,
        }
    }

    /// Axial width of the crest (the crest arc of a round thread, the crest flat of
    /// buttress), mm.
    pub fn crest_width_mm(&self) -> f64 {
        match self.profile {
            Profile::Round { xc, .. } => 2.0 * xc,
            Profile::Buttress { crest_w, .. } => crest_w,
        }
    }

    /// True pitch (lead) as rendered, mm.
    pub fn pitch_mm(&self) -> f64 {
        self.pitch_mm
    }

    /// True thread height as rendered, mm.
    pub fn thread_height_mm(&self) -> f64 {
        self.height_mm
    }

    /// True taper on diameter as rendered, mm/m.
    pub fn taper_mm_per_m(&self) -> f64 {
        2.0 * self.half_taper * 1e3
    }

    /// Crest radius at axial position z, mm.
    pub fn crest_radius_mm(&self, z_mm: f64) -> f64 {
        match &self.connection {
            Some(c) => c.crest_cone_mm(self, z_mm),
            None => self.crest_radius_at_face_mm - self.half_taper * z_mm,
        }
    }

    /// Tooth section f(x) for a phase x in [0, pitch): 0 on the crest, h_s at the root, mm.
    /// The crest (tooth of the box, nearest the axis) is centred at x = 0.
    pub fn section_mm(&self, x_mm: f64) -> f64 {
        match self.profile {
            Profile::Round {
                rc,
                rr,
                xc,
                xr,
                height,
                half_pitch,
            } => {
                let p = 2.0 * half_pitch;
                let mut x = x_mm.rem_euclid(p);
                if x > half_pitch {
                    x = p - x;
                }
                // x in [0, p/2]: crest arc, flank, root arc.
                if x <= xc {
                    rc - (rc * rc - x * x).sqrt()
                } else if x >= half_pitch - xr {
                    let y = half_pitch - x;
                    height - rr + (rr * rr - y * y).sqrt()
                } else {
                    // Flank of the sharp V (tip at f = -rc, slope sqrt(3)).
                    -rc + x * 3f64.sqrt()
                }
            }
            Profile::Buttress {
                height,
                crest_w,
                load_w,
                root_w,
                pitch,
            } => {
                // Crest flat centred on x = 0: [-crest_w/2, crest_w/2], then load flank,
                // root flat, stab flank back to the next crest.
                let x = (x_mm + 0.5 * crest_w).rem_euclid(pitch);
                if x <= crest_w {
                    0.0
                } else if x <= crest_w + load_w {
                    height * (x - crest_w) / load_w
                } else if x <= crest_w + load_w + root_w {
                    height
                } else {
                    let stab_w = pitch - crest_w - load_w - root_w;
                    height * (1.0 - (x - crest_w - load_w - root_w) / stab_w)
                }
            }
        }
    }

    fn profile_max_slope(&self) -> f64 {
        match self.profile {
            Profile::Round { .. } => 3f64.sqrt(),
            Profile::Buttress { height, load_w, .. } => height / load_w,
        }
    }

    /// Upper bound of |df/dx| of the tooth section.
    pub fn max_section_slope(&self) -> f64 {
        self.max_slope
    }

    /// Upper bound of the dent's radial slope, per mm along the wall.
    pub fn max_dent_slope(&self) -> f64 {
        match self.errors.dent {
            Some(d) => d.depth_mm.abs() / d.radius_mm * (-0.5f64).exp(),
            None => 0.0,
        }
    }

    /// Radial depth of the dent at (z, phi), mm (positive towards the axis).
    pub fn dent_mm(&self, z_mm: f64, phi_rad: f64) -> f64 {
        match self.errors.dent {
            None => 0.0,
            Some(d) => {
                let r = self.crest_radius_mm(z_mm);
                let mut dphi = phi_rad - d.azimuth_deg.to_radians();
                dphi = (dphi + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI)
                    - std::f64::consts::PI;
                let s = r * dphi;
                let dz = z_mm - d.axial_mm;
                d.depth_mm * (-(s * s + dz * dz) / (2.0 * d.radius_mm * d.radius_mm)).exp()
            }
        }
    }

    /// Helical phase of a point: axial offset from the crest of the thread turn, mm.
    pub fn phase_mm(&self, z_mm: f64, phi_rad: f64) -> f64 {
        z_mm - self.pitch_mm * phi_rad / (2.0 * std::f64::consts::PI)
    }

    /// Wall radius at (z, phi), mm.
    pub fn wall_radius_mm(&self, z_mm: f64, phi_rad: f64) -> f64 {
        if let Some(c) = &self.connection {
            return c.wall_radius_mm(self, z_mm, phi_rad);
        }
        self.crest_radius_mm(z_mm) + self.section_mm(self.phase_mm(z_mm, phi_rad))
            - self.dent_mm(z_mm, phi_rad)
    }

    /// Smallest wall radius over the axial range [z0, z1], mm (ignoring a dent).
    pub fn min_radius_mm(&self, z0: f64, z1: f64) -> f64 {
        self.crest_radius_mm(z0.max(z1))
    }

    /// Largest wall radius over the axial range [z0, z1], mm (ignoring a dent).
    pub fn max_radius_mm(&self, z0: f64, z1: f64) -> f64 {
        self.crest_radius_mm(z0.min(z1)) + self.height_mm
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_section_is_continuous_and_spans_the_height() {
        for form in [
            ThreadForm::Api10Rd,
            ThreadForm::Api8Rd,
            ThreadForm::Buttress,
        ] {
            let t = InternalThread::new(form, PipeSize::Tubing2_7_8, ThreadErrors::default())
                .expect("nominal thread");
            let p = t.pitch_mm();
            let n = 20000;
            let mut lo = f64::MAX;
            let mut hi = f64::MIN;
            let mut prev = t.section_mm(0.0);
            for i in 1..=n {
                let x = p * i as f64 / n as f64;
                let f = t.section_mm(x);
                let jump = (f - prev).abs();
                assert!(
                    jump <= t.max_section_slope() * p / n as f64 + 1e-9,
                    "{form:?}: jump {jump} at x={x}"
                );
                prev = f;
                lo = lo.min(f);
                hi = hi.max(f);
            }
            assert!(lo.abs() < 1e-6, "{form:?} crest at {lo}");
            assert!(
                (hi - form.spec().thread_height_mm).abs() < 1e-6,
                "{form:?} root {hi} vs {}",
                form.spec().thread_height_mm
            );
        }
    }

    #[test]
    fn nominal_root_truncation_matches_the_table() {
        // The 60 deg sharp V minus both truncations reproduces h_s to 1 um ([U] formula check).
        for form in [ThreadForm::Api10Rd, ThreadForm::Api8Rd] {
            let s = form.spec();
            if let ToothShape::Round {
                crest_truncation_mm,
                root_truncation_mm,
            } = s.shape
            {
                let big_h = 0.5 * s.pitch_mm / 30f64.to_radians().tan();
                let h = big_h - crest_truncation_mm - root_truncation_mm;
                assert!((h - s.thread_height_mm).abs() < 1.5e-3, "{form:?}: {h}");
            }
        }
    }

    #[test]
    fn errors_change_the_true_parameters() {
        let e = ThreadErrors {
            lead_error_mm_per_in: 0.10,
            taper_error_mm_per_m: 8.0,
            height_error_mm: -0.15,
            dent: None,
        };
        let t = InternalThread::new(ThreadForm::Api10Rd, PipeSize::Tubing2_7_8, e).expect("ok");
        assert!((t.pitch_mm() - 2.54 * (1.0 + 0.1 / 25.4)).abs() < 1e-12);
        assert!((t.taper_mm_per_m() - 70.5).abs() < 1e-9);
        assert!((t.thread_height_mm() - (1.41224 - 0.15)).abs() < 1e-9);
        let too_deep = ThreadErrors {
            height_error_mm: 0.5,
            ..Default::default()
        };
        let err = InternalThread::new(ThreadForm::Api10Rd, PipeSize::Tubing2_7_8, too_deep)
            .expect_err("root truncation would be negative");
        assert!(err.to_string().contains("height error"), "{err}");
    }

    #[test]
    fn wall_radius_is_helical_and_tapered() {
        let t = InternalThread::new(
            ThreadForm::Api8Rd,
            PipeSize::Tubing2_7_8,
            ThreadErrors::default(),
        )
        .expect("ok");
        // One full turn advances the helix by one pitch.
        let a = t.wall_radius_mm(10.0, 0.3);
        let b = t.wall_radius_mm(10.0 + t.pitch_mm(), 0.3 + 2.0 * std::f64::consts::PI);
        assert!((a - b - t.half_taper * t.pitch_mm()).abs() < 1e-12);
        // Crest radius shrinks into the box at half the taper on diameter.
        let d = t.crest_radius_mm(0.0) - t.crest_radius_mm(1000.0);
        assert!((d - 31.25).abs() < 1e-9);
        assert_eq!(
            ThreadForm::parse("api-8rd").expect("known"),
            ThreadForm::Api8Rd
        );
        assert!(ThreadForm::parse("m10").is_err());
    }
}
