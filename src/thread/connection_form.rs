//! The box of a whole connection: face, counterbore and chamfer, full-crest threads, the
//! imperfect threads where the thread runs out, the plain bore beyond, and the errors a
//! thread can carry along its length (lead drift, periodic and local lead errors, a taper
//! change, a local height error, dents, torn crests, chatter, ovality). Also the exact
//! figures of such a connection ([`connection_figures`]), the truth a scan is judged by.
//!
//! The wall, in the pipe frame (z from the box face, azimuth phi from pipe +X), is
//!
//! ```text
//! r(z, phi) = max(r_cut(z, phi), R_bore, r_cb(z)) + o(phi) - sum dents
//! r_cut     = min(r_c(z) + f(u) + k(z) s(f) + c(z, phi), r_vanish(z))
//! u         = zeta(z) - P phi / (2 pi),   z = zeta + e(zeta)
//! ```
//!
//! with `r_c` the crest cone (taper, taper error, taper change), `f` the tooth section of
//! [`InternalThread::section_mm`], `e` the lead displacement of the tooth whose nominal
//! position is `zeta`, `k s` the local height error (acting below the pitch line only, so the
//! crest and the pitch line keep their place), `c` chatter, `r_vanish` the run-out of the
//! thread past the full-crest end, `R_bore` the plain bore (equal to the crest cone at the
//! full-crest end: beyond it the crests are cut flat, "imperfect"), `r_cb` the counterbore and
//! its chamfer, `o` the ovality; a torn crest then takes material off a crest
//! (`r = max(r, r_c + o + T g)`). docs/twin-connection.md defines every truth figure.

use super::spec::{Dent, InternalThread, PipeSize, ThreadForm, ThreadSpecError, MM_PER_IN};
use crate::base::connection::{ConnectionFigures, Defect, ZValue, ZWindow};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// The box's shape along its length (API 5B-plausible figures; [U] where not confirmed).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BoxGeometry {
    /// Depth of the counterbore from the box face, mm.
    pub counterbore_depth_mm: f64,
    /// Counterbore diameter, mm (larger than the thread's root diameter at the face).
    pub counterbore_diameter_mm: f64,
    /// Slope of the chamfer from the counterbore into the thread, radial mm per axial mm
    /// (1 = 45 deg).
    pub chamfer_slope: f64,
    /// End of the full-crest threads, mm from the box face: the plain bore meets the crest
    /// cone here and the thread starts to run out.
    pub full_crest_end_mm: f64,
    /// Length of the run-out (imperfect threads), in pitches: the root rises to the plain
    /// bore over it.
    pub imperfect_threads: f64,
    /// Length of plain bore modelled beyond the end of the thread, mm.
    pub plain_bore_mm: f64,
}

impl BoxGeometry {
    /// The box of `form` in a `pipe` box: 2-7/8 in 10-round NUE and 8-round EUE tubing
    /// couplings (and a buttress box of the same bore).
    ///
    /// [U] every figure: API 5B tabulates counterbore diameter Q, depth q and the thread
    /// lengths per size, not in the project's references. Chosen so that (a) the counterbore
    /// clears the root at the face by 0.4 mm on radius, (b) the full-crest length exceeds 2 in
    /// (two 1 in lead windows; a 2-7/8 in coupling is 4.875 in (NUE) / 5.25 in (EUE) long [U],
    /// threaded from both ends), (c) the full-crest end falls half a pitch past a tooth of the
    /// clean helix at azimuth 0 (so lead errors of up to about P/3 do not change which teeth
    /// are full-crest), (d) the thread runs out over 3 pitches (2 for buttress).
    pub fn api(form: ThreadForm, pipe: PipeSize) -> BoxGeometry {
        let s = form.spec();
        let root_at_face = pipe.crest_diameter_at_face_mm() + 2.0 * s.thread_height_mm;
        let (q, teeth_to_end, imperfect) = match form {
            // 0.25 in counterbore; full crests to 25.5 P = 64.8 mm (2.55 in).
            ThreadForm::Api10Rd => (6.35, 25.5, 3.0),
            // 0.375 in counterbore; full crests to 22.5 P = 71.4 mm (2.81 in).
            ThreadForm::Api8Rd => (9.525, 22.5, 3.0),
            // 0.375 in counterbore; full crests to 17.5 P = 88.9 mm (3.5 in).
            ThreadForm::Buttress => (9.525, 17.5, 2.0),
        };
        BoxGeometry {
            counterbore_depth_mm: q,
            counterbore_diameter_mm: root_at_face + 0.8,
            chamfer_slope: 1.0,
            full_crest_end_mm: teeth_to_end * s.pitch_mm,
            imperfect_threads: imperfect,
            plain_bore_mm: 15.0,
        }
    }
}

/// A periodic lead error: the teeth displaced axially by `A sin(2 pi (zeta - z_first) / wavelength)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PeriodicLead {
    /// Amplitude of the axial displacement, mm.
    pub amplitude_mm: f64,
    /// Wavelength along the axis, mm.
    pub wavelength_mm: f64,
}

/// A lead error confined to one inch: the teeth in `[from_mm, from_mm + 1 in]` spread by
/// `error_mm_per_in`, the teeth beyond are displaced by it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LocalLead {
    /// Start of the inch (nominal tooth position), mm from the box face.
    pub from_mm: f64,
    /// Lead error over that inch, mm per inch.
    pub error_mm_per_in: f64,
}

/// A change of taper from some axial position on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TaperChange {
    /// Where the taper changes, mm from the box face.
    pub at_mm: f64,
    /// Change of the taper on diameter beyond it, mm/m (positive: the cone narrows faster).
    pub delta_mm_per_m: f64,
}

/// A thread height error over part of the length (the root cut deeper or shallower; crests
/// and the pitch line keep their place).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LocalHeight {
    /// Start of the region, mm from the box face.
    pub from_mm: f64,
    /// End of the region, mm from the box face.
    pub to_mm: f64,
    /// Height error in the region, mm (negative: a shallower thread).
    pub delta_mm: f64,
}

/// A torn crest: material torn off a crest, a Gaussian patch down to `depth_mm` below it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TornCrest {
    /// Axial position of the centre, mm from the box face.
    pub axial_mm: f64,
    /// Azimuth of the centre in the pipe frame, degrees.
    pub azimuth_deg: f64,
    /// Depth below the crest at the centre, mm (positive).
    pub depth_mm: f64,
    /// 1-sigma radius of the patch, mm (along the wall).
    pub radius_mm: f64,
}

/// Chatter: a small periodic radial ripple `A sin(2 pi z / wavelength + lobes phi)` on the cut
/// thread surface.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Chatter {
    /// Radial amplitude, mm.
    pub amplitude_mm: f64,
    /// Axial wavelength, mm.
    pub wavelength_mm: f64,
    /// Lobes per turn (0: a purely axial ripple).
    pub lobes: u32,
}

/// Ovality: the diameter at `major_azimuth_deg` is `ovality_mm` larger than 90 deg away.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Ovality {
    /// Difference of the two diameters, mm.
    pub ovality_mm: f64,
    /// Azimuth of the larger diameter, degrees.
    pub major_azimuth_deg: f64,
}

/// The errors a connection carries along its length (on top of [`super::spec::ThreadErrors`],
/// whose lead, taper and height errors apply uniformly).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ConnectionErrors {
    /// Lead drift: the cumulative lead error between the first and last full-crest teeth,
    /// mm (a linear displacement of the teeth; zero at the first full-crest tooth).
    pub lead_drift_mm: f64,
    /// A periodic lead error.
    pub periodic_lead: Option<PeriodicLead>,
    /// A lead error in one inch only.
    pub local_lead: Option<LocalLead>,
    /// A change of taper at some z.
    pub taper_change: Option<TaperChange>,
    /// A height error over a few teeth.
    pub local_height: Option<LocalHeight>,
    /// Dents (Gaussian, towards the axis for a positive depth).
    pub dents: Vec<Dent>,
    /// Torn crests.
    pub torn_crests: Vec<TornCrest>,
    /// Chatter.
    pub chatter: Option<Chatter>,
    /// Ovality.
    pub ovality: Option<Ovality>,
}

/// The connection part of an [`InternalThread`] built by [`InternalThread::with_connection`]:
/// the geometry, the errors and what the wall and its Lipschitz bound need.
#[derive(Debug, Clone, PartialEq)]
pub struct ConnectionWall {
    /// The box's shape.
    pub geometry: BoxGeometry,
    /// The errors along the length.
    pub errors: ConnectionErrors,
    cb_radius: f64,
    bore_radius: f64,
    root_at_end: f64,
    vanish_slope: f64,
    thread_end: f64,
    lead_a: f64,
    lead_b: f64,
    has_lead: bool,
    pitch_line: f64,
    height: f64,
    pitch: f64,
    lz: f64,
    lphi: f64,
    arc_slope: f64,
    r_max: f64,
    r_min: f64,
}

/// Crest-cone radius with the connection's taper change (no recursion into the wall).
fn crest_cone(th: &InternalThread, e: &ConnectionErrors, z: f64) -> f64 {
    let mut r = th.base_crest_radius_mm(z);
    if let Some(tc) = e.taper_change {
        r -= 0.5 * tc.delta_mm_per_m * 1e-3 * (z - tc.at_mm).max(0.0);
    }
    r
}

fn wrap_pi(a: f64) -> f64 {
    (a + PI).rem_euclid(2.0 * PI) - PI
}

impl ConnectionWall {
    /// Builds the connection wall of `th` (whose pitch, height and taper it keeps).
    pub(crate) fn new(
        th: &InternalThread,
        geometry: BoxGeometry,
        errors: ConnectionErrors,
    ) -> Result<ConnectionWall, ThreadSpecError> {
        let form = th.spec.form.name();
        let bad = |what: &str, value: f64, expected: &str| ThreadSpecError::Impossible {
            form: form.into(),
            what: what.into(),
            value,
            expected: expected.into(),
        };
        let g = geometry;
        let h = th.thread_height_mm();
        let p = th.pitch_mm();
        let root_face = th.base_crest_radius_mm(0.0) + h;
        if !(g.counterbore_depth_mm.is_finite() && g.counterbore_depth_mm >= 0.0) {
            return Err(bad(
                "counterbore depth (mm)",
                g.counterbore_depth_mm,
                "0 or more",
            ));
        }
        if !(0.5 * g.counterbore_diameter_mm > root_face && g.counterbore_diameter_mm < 1e4) {
            return Err(bad(
                "counterbore diameter (mm)",
                g.counterbore_diameter_mm,
                &format!(
                    "more than the root diameter at the face, {:.3} mm",
                    2.0 * root_face
                ),
            ));
        }
        if !(g.chamfer_slope > 0.05 && g.chamfer_slope <= 5.0) {
            return Err(bad("chamfer slope", g.chamfer_slope, "0.05 to 5"));
        }
        let chamfer_end = g.counterbore_depth_mm
            + (0.5 * g.counterbore_diameter_mm - root_face + h) / g.chamfer_slope;
        if !(g.full_crest_end_mm > chamfer_end + 4.0 * p && g.full_crest_end_mm < 2000.0) {
            return Err(bad(
                "full-crest end (mm)",
                g.full_crest_end_mm,
                &format!(
                    "at least 4 pitches past the chamfer, above {:.2} mm",
                    chamfer_end + 4.0 * p
                ),
            ));
        }
        if !(g.imperfect_threads >= 0.5 && g.imperfect_threads <= 20.0) {
            return Err(bad(
                "imperfect threads",
                g.imperfect_threads,
                "0.5 to 20 pitches",
            ));
        }
        if !(g.plain_bore_mm >= 0.0 && g.plain_bore_mm <= 500.0) {
            return Err(bad("plain bore (mm)", g.plain_bore_mm, "0 to 500"));
        }
        let e = &errors;
        let finite = |what: &str, v: f64, lim: f64| {
            if v.is_finite() && v.abs() <= lim {
                Ok(())
            } else {
                Err(bad(what, v, &format!("-{lim} to {lim}")))
            }
        };
        finite("lead drift (mm)", e.lead_drift_mm, 2.0)?;
        let mut e_slope = 0.0;
        if let Some(pl) = e.periodic_lead {
            finite("periodic lead amplitude (mm)", pl.amplitude_mm, 1.0)?;
            if !(pl.wavelength_mm.is_finite() && pl.wavelength_mm >= 1.0) {
                return Err(bad(
                    "periodic lead wavelength (mm)",
                    pl.wavelength_mm,
                    "1 mm or more",
                ));
            }
            e_slope += pl.amplitude_mm.abs() * 2.0 * PI / pl.wavelength_mm;
        }
        if let Some(ll) = e.local_lead {
            finite("local lead error (mm/in)", ll.error_mm_per_in, 2.0)?;
            finite("local lead start (mm)", ll.from_mm, 2000.0)?;
            e_slope += ll.error_mm_per_in.abs() / MM_PER_IN;
        }
        if let Some(tc) = e.taper_change {
            finite("taper change (mm/m)", tc.delta_mm_per_m, 100.0)?;
            finite("taper change position (mm)", tc.at_mm, 2000.0)?;
        }
        let f_p = th.pitch_line_depth_mm();
        if let Some(lh) = e.local_height {
            finite("local height error (mm)", lh.delta_mm, 0.5 * (h - f_p))?;
            if !(lh.from_mm.is_finite() && lh.to_mm.is_finite() && lh.to_mm > lh.from_mm) {
                return Err(bad(
                    "local height region end (mm)",
                    lh.to_mm,
                    "after its start",
                ));
            }
        }
        let mut dents: Vec<Dent> = e.dents.clone();
        dents.extend(th.errors.dent);
        let mut dent_depth = 0.0;
        let mut dent_z = 0.0;
        let mut arc_slope = 0.0;
        for d in &dents {
            if !(d.radius_mm > 0.05
                && d.depth_mm.abs() < 2.0
                && d.axial_mm.is_finite()
                && d.azimuth_deg.is_finite())
            {
                return Err(bad(
                    "dent radius (mm)",
                    d.radius_mm,
                    "a radius above 0.05 mm and a depth below 2 mm",
                ));
            }
            dent_depth += d.depth_mm.abs();
            let slope = d.depth_mm.abs() / d.radius_mm * (-0.5f64).exp();
            dent_z += slope;
            arc_slope += slope;
        }
        let mut torn_z: f64 = 0.0;
        for t in &e.torn_crests {
            if !(t.radius_mm > 0.05
                && t.depth_mm > 0.0
                && t.depth_mm < h
                && t.axial_mm.is_finite()
                && t.azimuth_deg.is_finite())
            {
                return Err(bad(
                    "torn crest depth (mm)",
                    t.depth_mm,
                    "above 0 and below the thread height, radius above 0.05 mm",
                ));
            }
            let s = t.depth_mm / t.radius_mm * (-0.5f64).exp();
            torn_z += s;
            arc_slope += s;
        }
        let mut chatter_z = 0.0;
        let mut chatter_phi = 0.0;
        let mut ripple = 0.0;
        if let Some(c) = e.chatter {
            finite("chatter amplitude (mm)", c.amplitude_mm, 0.2)?;
            if !(c.wavelength_mm.is_finite() && c.wavelength_mm >= 0.05) {
                return Err(bad(
                    "chatter wavelength (mm)",
                    c.wavelength_mm,
                    "0.05 mm or more",
                ));
            }
            if c.lobes > 1000 {
                return Err(bad("chatter lobes", c.lobes as f64, "0 to 1000"));
            }
            chatter_z = c.amplitude_mm.abs() * 2.0 * PI / c.wavelength_mm;
            chatter_phi = c.amplitude_mm.abs() * c.lobes as f64;
            ripple = c.amplitude_mm.abs();
        }
        let mut oval = 0.0;
        if let Some(o) = e.ovality {
            finite("ovality (mm)", o.ovality_mm, 5.0)?;
            finite("ovality azimuth (deg)", o.major_azimuth_deg, 1e4)?;
            oval = o.ovality_mm.abs();
        }
        if e_slope > 0.2 {
            return Err(bad(
                "lead error slope (periodic and local)",
                e_slope,
                "below 0.2 mm per mm",
            ));
        }
        // The clean helix's first and last full-crest teeth at azimuth 0 (where the drift and
        // the periodic lead error are anchored).
        let crest_w = th.crest_width_mm();
        let bore_radius = crest_cone(th, e, g.full_crest_end_mm);
        let n_first = ((chamfer_end + 0.5 * crest_w) / p).ceil();
        let n_last = ((g.full_crest_end_mm - 0.5 * crest_w) / p).floor();
        let lead_a = n_first * p;
        let lead_b = n_last * p;
        if lead_b - lead_a < 2.0 * p {
            return Err(bad(
                "full-crest end (mm)",
                g.full_crest_end_mm,
                "room for 3 full-crest teeth",
            ));
        }
        e_slope += e.lead_drift_mm.abs() / (lead_b - lead_a);
        if e_slope > 0.2 {
            return Err(bad(
                "lead error slope (drift, periodic and local)",
                e_slope,
                "below 0.2 mm per mm",
            ));
        }
        let vanish_slope = h / (g.imperfect_threads * p);
        let root_at_end = bore_radius + h;
        let thread_end = g.full_crest_end_mm + g.imperfect_threads * p;
        let ht_max = th.taper_mm_per_m() * 0.5e-3
            + e.taper_change
                .map_or(0.0, |t| 0.5e-3 * t.delta_mm_per_m.max(0.0));
        let s = th.max_section_slope();
        let (kh, ramp_slope) = match e.local_height {
            Some(lh) => (lh.delta_mm.abs() / (h - f_p), lh.delta_mm.abs() * 2.0 / p),
            None => (0.0, 0.0),
        };
        let dzeta = 1.0 / (1.0 - e_slope);
        let thread_z = ht_max + s * (1.0 + kh) * dzeta + ramp_slope + chatter_z;
        // The max of the pieces has the largest of their slopes; the dents subtract after it.
        let lz = thread_z
            .max(vanish_slope)
            .max(g.chamfer_slope)
            .max(ht_max + torn_z)
            + dent_z;
        let lphi = s * (1.0 + kh) * p / (2.0 * PI) + chatter_phi + 0.5 * oval;
        let length = thread_end + g.plain_bore_mm;
        let r_min =
            bore_radius.min(crest_cone(th, e, length)) - dent_depth - 0.25 * oval - ripple - 2.0;
        let r_max = 0.5 * g.counterbore_diameter_mm + h + 0.25 * oval + ripple;
        let has_lead =
            e.lead_drift_mm != 0.0 || e.periodic_lead.is_some() || e.local_lead.is_some();
        let mut errors = errors;
        errors.dents = dents;
        Ok(ConnectionWall {
            geometry,
            errors,
            cb_radius: 0.5 * g.counterbore_diameter_mm,
            bore_radius,
            root_at_end,
            vanish_slope,
            thread_end,
            lead_a,
            lead_b,
            has_lead,
            pitch_line: f_p,
            height: h,
            pitch: p,
            lz,
            lphi,
            arc_slope,
            r_max,
            r_min: r_min.max(1.0),
        })
    }

    /// Axial length of the modelled box (thread end plus plain bore), mm.
    pub fn length_mm(&self) -> f64 {
        self.thread_end + self.geometry.plain_bore_mm
    }

    /// End of the thread (the root has risen to the plain bore), mm from the box face.
    pub fn thread_end_mm(&self) -> f64 {
        self.thread_end
    }

    /// Radius of the plain bore beyond the full-crest end (the crest cone there), mm.
    pub fn bore_radius_mm(&self) -> f64 {
        self.bore_radius
    }

    /// Axial displacement of the tooth whose nominal (clean-helix) position is `zeta`, mm.
    pub fn lead_displacement_mm(&self, zeta: f64) -> f64 {
        if !self.has_lead {
            return 0.0;
        }
        let e = &self.errors;
        let mut d = e.lead_drift_mm * (zeta - self.lead_a) / (self.lead_b - self.lead_a);
        if let Some(pl) = e.periodic_lead {
            d += pl.amplitude_mm * (2.0 * PI * (zeta - self.lead_a) / pl.wavelength_mm).sin();
        }
        if let Some(ll) = e.local_lead {
            d += ll.error_mm_per_in * ((zeta - ll.from_mm) / MM_PER_IN).clamp(0.0, 1.0);
        }
        d
    }

    /// Nominal position zeta of the thread at axial position z (inverse of z = zeta + e(zeta)).
    fn nominal_z(&self, z: f64) -> f64 {
        if !self.has_lead {
            return z;
        }
        let mut zeta = z;
        for _ in 0..6 {
            zeta = z - self.lead_displacement_mm(zeta);
        }
        zeta
    }

    fn oval(&self, phi: f64) -> f64 {
        match self.errors.ovality {
            Some(o) => 0.25 * o.ovality_mm * (2.0 * (phi - o.major_azimuth_deg.to_radians())).cos(),
            None => 0.0,
        }
    }

    /// The cut thread surface before the bore, counterbore and ovality: (radius, whether the
    /// run-out caps it).
    fn cut(&self, th: &InternalThread, z: f64, phi: f64) -> (f64, bool) {
        let e = &self.errors;
        let rc = crest_cone(th, e, z);
        let u = self.nominal_z(z) - self.pitch * phi / (2.0 * PI);
        let f = th.section_mm(u);
        let mut r = rc + f;
        if let Some(lh) = e.local_height {
            let ramp = 0.5 * self.pitch;
            let w = if z < lh.from_mm {
                (1.0 - (lh.from_mm - z) / ramp).max(0.0)
            } else if z > lh.to_mm {
                (1.0 - (z - lh.to_mm) / ramp).max(0.0)
            } else {
                1.0
            };
            if w > 0.0 {
                let s = ((f - self.pitch_line) / (self.height - self.pitch_line)).clamp(0.0, 1.0);
                r += lh.delta_mm * w * s;
            }
        }
        if let Some(c) = e.chatter {
            r += c.amplitude_mm * (2.0 * PI * z / c.wavelength_mm + c.lobes as f64 * phi).sin();
        }
        if z > self.geometry.full_crest_end_mm {
            let cap = self.root_at_end - self.vanish_slope * (z - self.geometry.full_crest_end_mm);
            if cap < r {
                return (cap, true);
            }
        }
        (r, false)
    }

    fn counterbore(&self, z: f64) -> f64 {
        let g = &self.geometry;
        self.cb_radius - g.chamfer_slope * (z - g.counterbore_depth_mm).max(0.0)
    }

    /// Whether the thread surface itself (not the counterbore, chamfer, plain bore or
    /// run-out) forms the wall at (z, phi).
    pub fn is_thread_surface(&self, th: &InternalThread, z: f64, phi: f64) -> bool {
        let (r, capped) = self.cut(th, z, phi);
        !capped && r >= self.bore_radius && r >= self.counterbore(z)
    }

    /// Wall radius at (z, phi), mm.
    pub fn wall_radius_mm(&self, th: &InternalThread, z: f64, phi: f64) -> f64 {
        let e = &self.errors;
        let (cut, _) = self.cut(th, z, phi);
        let oval = self.oval(phi);
        let mut r = cut.max(self.bore_radius).max(self.counterbore(z)) + oval;
        if e.dents.is_empty() && e.torn_crests.is_empty() {
            return r;
        }
        let rc = crest_cone(th, e, z);
        for d in &e.dents {
            let s = rc * wrap_pi(phi - d.azimuth_deg.to_radians());
            let dz = z - d.axial_mm;
            r -= d.depth_mm * (-(s * s + dz * dz) / (2.0 * d.radius_mm * d.radius_mm)).exp();
        }
        for t in &e.torn_crests {
            let s = rc * wrap_pi(phi - t.azimuth_deg.to_radians());
            let dz = z - t.axial_mm;
            let g = (-(s * s + dz * dz) / (2.0 * t.radius_mm * t.radius_mm)).exp();
            r = r.max(rc + oval + t.depth_mm * g);
        }
        r
    }

    /// Lipschitz bound of the gap rho - r_wall along a unit ray with axial and transverse
    /// direction components `dz`, `dxy`, at radius `rho` from the axis.
    pub fn gap_lipschitz(&self, dz: f64, dxy: f64, rho: f64) -> f64 {
        let rho = rho.max(self.r_min);
        1.0 + self.lz * dz + (self.lphi + self.arc_slope * self.r_max) * dxy / rho + 1e-9
    }

    /// A radius the wall never goes below, less a margin, mm.
    pub fn min_radius_mm(&self) -> f64 {
        self.r_min
    }

    /// Crest-cone radius at z (taper, taper error and taper change), mm.
    pub fn crest_cone_mm(&self, th: &InternalThread, z: f64) -> f64 {
        crest_cone(th, &self.errors, z)
    }
}

/// One tooth of a connection at one azimuth: its crest centre and whether its crest is whole.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Tooth {
    /// Tooth number (the crest of the clean helix at azimuth 0 sits at index x pitch).
    pub index: i64,
    /// Axial position of the crest centre at the azimuth, mm from the box face.
    pub z_mm: f64,
    /// Whether the whole crest is the thread surface (not chamfered, cut by the bore or run out).
    pub full_crest: bool,
}

/// The teeth of a connection thread along azimuth `azimuth_deg` (crest centres: the helical
/// phase u = 0, lead errors included), from the box face to the end of the thread. `None` for
/// a thread without a connection.
pub fn teeth(th: &InternalThread, azimuth_deg: f64) -> Option<Vec<Tooth>> {
    let c = th.connection_wall()?;
    let phi = azimuth_deg.to_radians();
    let p = th.pitch_mm();
    let shift = p * phi.rem_euclid(2.0 * PI) / (2.0 * PI);
    let half_w = 0.5 * th.crest_width_mm();
    let mut out = Vec::new();
    let mut n: i64 = -1;
    loop {
        let zeta = n as f64 * p + shift;
        let z = zeta + c.lead_displacement_mm(zeta);
        if z > c.thread_end_mm() + p {
            break;
        }
        if z >= 0.0 {
            let full = (-10..=10).all(|k| {
                let zk = z + half_w * k as f64 / 10.0;
                c.is_thread_surface(th, zk, phi)
            });
            out.push(Tooth {
                index: n,
                z_mm: z,
                full_crest: full,
            });
        }
        n += 1;
    }
    Some(out)
}

/// Pitch diameter at z: twice the crest cone plus the pitch-line depth (the mean of the
/// diameters over azimuth; chatter, dents and torn crests excluded), mm.
pub fn pitch_diameter_mm(th: &InternalThread, z: f64) -> f64 {
    let rc = match th.connection_wall() {
        Some(c) => c.crest_cone_mm(th, z),
        None => th.crest_radius_mm(z),
    };
    2.0 * (rc + th.pitch_line_depth_mm())
}

/// Thread height of tooth `index` along azimuth `azimuth_deg`, perpendicular to the axis:
/// the mean of the wall radius at the centres of its two neighbouring roots (helical phase
/// u = -P/2 and +P/2) less the wall radius at its crest centre (u = 0), lead errors included,
/// mm. `None` without a connection.
pub fn tooth_height_mm(th: &InternalThread, index: i64, azimuth_deg: f64) -> Option<f64> {
    let c = th.connection_wall()?;
    let phi = azimuth_deg.to_radians();
    let p = th.pitch_mm();
    let shift = p * phi.rem_euclid(2.0 * PI) / (2.0 * PI);
    let at = |k: f64| {
        let zeta = (index as f64 + k) * p + shift;
        th.wall_radius_mm(zeta + c.lead_displacement_mm(zeta), phi)
    };
    Some(0.5 * (at(-0.5) + at(0.5)) - at(0.0))
}

/// The exact figures of a connection along azimuth `azimuth_deg` (docs/twin-connection.md
/// defines each); `None` for a thread without a connection or with fewer than 2 full-crest
/// teeth.
pub fn connection_figures(th: &InternalThread, azimuth_deg: f64) -> Option<ConnectionFigures> {
    let c = th.connection_wall()?;
    let all = teeth(th, azimuth_deg)?;
    let first = all.iter().position(|t| t.full_crest)?;
    let last = all.iter().rposition(|t| t.full_crest)?;
    if last <= first {
        return None;
    }
    let full = &all[first..=last];
    let spec = th.spec;
    let per_in = spec.tpi.round() as usize;
    let nominal_in = per_in as f64 * spec.pitch_mm;
    let mut lead_1in = Vec::new();
    let mut taper_1in = Vec::new();
    let mut k = 0;
    while k + per_in < full.len() {
        let (a, b) = (full[k].z_mm, full[k + per_in].z_mm);
        lead_1in.push(ZWindow {
            z_from_mm: a,
            z_to_mm: b,
            value: b - a - nominal_in,
        });
        taper_1in.push(ZWindow {
            z_from_mm: a,
            z_to_mm: b,
            value: (pitch_diameter_mm(th, a) - pitch_diameter_mm(th, b)) / (b - a) * 1e3,
        });
        k += per_in;
    }
    let (z0, z1) = (full[0].z_mm, full[full.len() - 1].z_mm);
    let steps = (full[full.len() - 1].index - full[0].index) as f64;
    let pitch_diameter = full
        .iter()
        .map(|t| ZValue {
            z_mm: t.z_mm,
            value: pitch_diameter_mm(th, t.z_mm),
        })
        .collect();
    let thread_height = full
        .iter()
        .map(|t| ZValue {
            z_mm: t.z_mm,
            value: tooth_height_mm(th, t.index, azimuth_deg).unwrap_or(f64::NAN),
        })
        .collect();
    let e = &c.errors;
    let mut defects: Vec<Defect> = e
        .dents
        .iter()
        .map(|d| Defect {
            z_mm: d.axial_mm,
            azimuth_deg: d.azimuth_deg.rem_euclid(360.0),
            depth_mm: d.depth_mm,
        })
        .collect();
    defects.extend(e.torn_crests.iter().map(|t| Defect {
        z_mm: t.axial_mm,
        azimuth_deg: t.azimuth_deg.rem_euclid(360.0),
        depth_mm: -t.depth_mm,
    }));
    Some(ConnectionFigures {
        lead_1in,
        cumulative_lead_error_mm: z1 - z0 - steps * spec.pitch_mm,
        taper_mm_per_m: (pitch_diameter_mm(th, z0) - pitch_diameter_mm(th, z1)) / (z1 - z0) * 1e3,
        taper_1in,
        pitch_diameter_mm: pitch_diameter,
        thread_height_mm: thread_height,
        ovality_mm: e.ovality.map_or(0.0, |o| o.ovality_mm.abs()),
        full_crest_length_mm: z1 - z0,
        full_crest_from_mm: z0,
        defects,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::thread::spec::ThreadErrors;

    fn box_of(form: ThreadForm, e: ConnectionErrors) -> InternalThread {
        InternalThread::new(form, PipeSize::Tubing2_7_8, ThreadErrors::default())
            .expect("nominal")
            .with_connection(BoxGeometry::api(form, PipeSize::Tubing2_7_8), e)
            .expect("connection")
    }

    #[test]
    fn the_wall_is_continuous_within_its_lipschitz_bound() {
        let e = ConnectionErrors {
            lead_drift_mm: 0.2,
            local_lead: Some(LocalLead {
                from_mm: 30.0,
                error_mm_per_in: 0.1,
            }),
            local_height: Some(LocalHeight {
                from_mm: 20.0,
                to_mm: 27.0,
                delta_mm: -0.15,
            }),
            chatter: Some(Chatter {
                amplitude_mm: 0.002,
                wavelength_mm: 0.8,
                lobes: 7,
            }),
            ovality: Some(Ovality {
                ovality_mm: 0.05,
                major_azimuth_deg: 30.0,
            }),
            // On the sampled azimuth (0.7 rad), steep: their slopes add to the thread's.
            dents: vec![Dent {
                axial_mm: 33.0,
                azimuth_deg: 0.7f64.to_degrees(),
                depth_mm: 0.5,
                radius_mm: 0.3,
            }],
            torn_crests: vec![TornCrest {
                axial_mm: 45.0,
                azimuth_deg: 0.7f64.to_degrees(),
                depth_mm: 0.4,
                radius_mm: 0.3,
            }],
            ..Default::default()
        };
        for form in [ThreadForm::Api10Rd, ThreadForm::Buttress] {
            let th = box_of(form, e.clone());
            let c = th.connection_wall().expect("connection");
            let phi = 0.7;
            let rho = c.bore_radius_mm();
            let n = 400_000;
            let len = c.length_mm();
            let bound = c.gap_lipschitz(1.0, 0.0, rho) - 1.0;
            let mut prev = th.wall_radius_mm(0.0, phi);
            for i in 1..=n {
                let z = len * i as f64 / n as f64;
                let r = th.wall_radius_mm(z, phi);
                assert!(
                    (r - prev).abs() <= bound * len / n as f64 + 1e-9,
                    "{form:?} z {z}"
                );
                prev = r;
            }
        }
    }

    #[test]
    fn the_nominal_inverse_lead_map_is_exact() {
        let th = box_of(
            ThreadForm::Api8Rd,
            ConnectionErrors {
                lead_drift_mm: 0.3,
                periodic_lead: Some(PeriodicLead {
                    amplitude_mm: 0.01,
                    wavelength_mm: 20.0,
                }),
                ..Default::default()
            },
        );
        let c = th.connection_wall().expect("connection");
        for i in 0..100 {
            let zeta = i as f64 * 0.9;
            let z = zeta + c.lead_displacement_mm(zeta);
            assert!((c.nominal_z(z) - zeta).abs() < 1e-10);
        }
    }
}
