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
//!
//! Rooms: the tooth form ([`form`]), the wall fit ([`wall`]), the section ([`section`]), the
//! verdict ([`verdict`]) and the frame combination ([`combine`]). With a caller-owned
//! [`SectionScratch`], fitting a section and combining sections allocate nothing once the
//! scratch has seen walls of the size.

pub mod combine;
pub mod form;
pub mod section;
pub mod verdict;
pub mod wall;

pub use combine::{
    combine_frames, combine_sections, combine_weighted, CaptureParams, Combined, RejectedFrame,
    ThreadParams, FRAME_OUTLIER_SIGMAS, U_FLOOR,
};
pub use form::{FormKind, ThreadNominal, Tolerance, ToothForm};
pub use section::{fit_section, lead_error_per_inch, SectionParams, SectionScratch};
pub use verdict::{ElementVerdict, Verdict};
pub use wall::{
    fit_wall, SectionTeeth, ToothValues, WallFit, WallScratch, WallTeeth,
    BUTTRESS_CORNER_EXCLUSION_MM, JUNCTION_EXCLUSION_MM, MAX_SECTION_TEETH, MAX_WALL_TEETH,
    MIN_LOAD_FLANK_POINTS, RESIDUAL_CORRELATION_MAX_LAG,
};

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

#[cfg(test)]
mod tests {
    use super::form::Shape;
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
        let fit = fit_wall(&pts, &f, &mut WallScratch::default()).unwrap();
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
            let fit = fit_wall(&pts, &nom.form, &mut WallScratch::default()).expect("fit");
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
            let full = fit_wall(&with_load, &nom.form, &mut WallScratch::default()).expect("fit");
            assert!(full.crest_flat_fitted, "seed {seed}: {full:?}");
            let fit = fit_wall(&without, &nom.form, &mut WallScratch::default()).expect("fit");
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
            fit_wall(&pts, &nom.form, &mut WallScratch::default()),
            Err(ParamError::TooFewPoints { .. })
        ));
    }
}
