//! The section: two opposite walls fitted and combined about their middle meridian (taper on
//! diameter, thread height perpendicular to the axis, pitch along the meridian).

use super::form::ThreadNominal;
use super::wall::{fit_wall, SectionTeeth, WallFit, WallScratch};
use super::ParamError;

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
    /// Per-tooth pitch of both walls, mm (at most [`super::wall::MAX_SECTION_TEETH`]).
    pub per_tooth_pitch_mm: SectionTeeth,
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
        for z in f.tooth_z_mm.iter_mut().chain(f.deviation_z_mm.iter_mut()) {
            *z *= k;
        }
        // Envelopes measured perpendicular to the meridian rather than to the probe axis.
        let scale = f.slope.atan().cos() / (f.slope.atan() - tau).cos();
        f.thread_height_mm *= scale;
        for h in f.tooth_height_mm.iter_mut() {
            *h *= scale;
        }
    }
    fa.slope = half.tan();
    fb.slope = half.tan();
    let mut per_tooth = SectionTeeth::default();
    per_tooth.extend(fa.per_tooth_pitch_mm());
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

/// Reusable buffers for [`fit_section`], owned by the caller: after the first section of a
/// size, sections up to that size allocate nothing.
#[derive(Debug, Default, Clone)]
pub struct SectionScratch {
    fit: WallScratch,
}

impl SectionScratch {
    /// Scratch sized for walls of up to `points` points (its first fit allocates nothing).
    pub fn with_capacity(points: usize) -> SectionScratch {
        let mut s = SectionScratch::default();
        s.fit.reserve(points);
        s
    }

    /// Sets the junction zone of the round-form wall fits, mm (`None` = the default
    /// [`super::wall::JUNCTION_EXCLUSION_MM`]).
    pub fn set_junction_exclusion_mm(&mut self, mm: Option<f64>) {
        self.fit.set_junction_exclusion_mm(mm);
    }

    /// Sets the blur the round-form crest and root levels are corrected for, mm on the wall
    /// (`None` = none; see [`super::wall::line_smoothing_sigma_mm`]).
    pub fn set_line_smoothing_mm(&mut self, sigma_mm: Option<f64>) {
        self.fit.set_line_smoothing_mm(sigma_mm);
    }
}

/// Lead error per inch (API: error of the axial length of one inch of threads), mm.
pub fn lead_error_per_inch(pitch_mm: f64, nominal_pitch_mm: f64) -> f64 {
    (pitch_mm / nominal_pitch_mm - 1.0) * 25.4
}
