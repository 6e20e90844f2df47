//! The stitching on synthetic scans: walls as a frame would see them of a thread whose tooth
//! positions, taper, heights and defects are known exactly.

use super::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// A synthetic box thread and scan.
#[derive(Clone)]
struct Synth {
    pitch: f64,
    /// Lead deviation e(z) added to every crest position, mm.
    lead: fn(f64) -> f64,
    /// Taper on diameter, mm/m.
    taper: f64,
    /// Pitch diameter at z = 0, mm.
    pd0: f64,
    /// Height of each tooth at z, mm.
    height: fn(f64) -> f64,
    /// Crests full from .. to, mm.
    full: (f64, f64),
    /// Stage positions and the true corrections (true travel minus reported).
    stages: Vec<f64>,
    errors: Vec<f64>,
    /// Per-face axial offsets (azimuth errors), mm.
    face_offset: [f64; 4],
    /// A dent (z, azimuth, depth).
    dent: Option<(f64, f64, f64)>,
    /// Teeth shorter all round (those whose crest at azimuth 0 is from z to z; the height
    /// change), departing from the form by half the change on every face.
    short: Option<(f64, f64, f64)>,
    /// Ovality amplitude: section 0 diameter minus section 1's, mm.
    ovality: f64,
    /// Visible half-length of a face in the probe frame, mm.
    half_fov: f64,
    /// Noise of a crest position, of a height, of a pitch diameter, mm.
    noise: (f64, f64, f64),
    rotation_per_frame: f64,
    frames_per_position: usize,
}

fn nominal() -> ThreadNominal {
    ThreadNominal::api_round(10)
}

impl Synth {
    fn clean() -> Synth {
        let p = 2.54;
        let stages: Vec<f64> = (0..8).map(|k| 8.0 * k as f64).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let errors = stages
            .iter()
            .enumerate()
            .map(|(k, _)| if k % 3 == 2 { 0.030 } else { 0.0 } + rng.gen_range(-0.010..0.010))
            .collect();
        Synth {
            pitch: p,
            lead: |_| 0.0,
            taper: 62.5,
            pd0: 72.0,
            height: |_| nominal().form.thread_height_mm(),
            full: (4.0, 62.0),
            stages,
            errors,
            face_offset: [0.0, 0.004, -0.003, 0.002],
            dent: None,
            short: None,
            ovality: 0.0,
            half_fov: 5.45,
            noise: (0.0015, 0.003, 0.003),
            rotation_per_frame: 0.0,
            frames_per_position: 1,
        }
    }

    /// The walls and sections the scan sees; the probe frame's z = pipe z - true travel.
    fn observe(&self, seed: u64) -> (Vec<WallObs>, Vec<SectionObs>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n_t = Normal::new(0.0, self.noise.0).expect("sd");
        let n_h = Normal::new(0.0, self.noise.1).expect("sd");
        let n_d = Normal::new(0.0, self.noise.2).expect("sd");
        let (mut walls, mut sections) = (Vec::new(), Vec::new());
        let mut frame = 0u64;
        for (k, (&stage, &err)) in self.stages.iter().zip(&self.errors).enumerate() {
            let s_true = stage + err;
            for j in 0..self.frames_per_position {
                let rot = self.rotation_per_frame * j as f64;
                for face in 0..4u8 {
                    let phi = 45.0 + 90.0 * face as f64 + rot;
                    let mut w = WallObs {
                        position: k as u32,
                        frame,
                        face,
                        azimuth_deg: phi,
                        stage_mm: stage,
                        rms_um: 3.0,
                        ..WallObs::default()
                    };
                    let lo = s_true - self.half_fov;
                    let hi = s_true + self.half_fov;
                    let n0 = ((lo - self.pitch * phi / 360.0) / self.pitch).ceil() as i64 - 1;
                    for n in n0..n0 + 8 {
                        let z0 = n as f64 * self.pitch + self.pitch * phi / 360.0;
                        let z = z0 + (self.lead)(z0) + self.face_offset[face as usize];
                        // Teeth wholly in view only (the wall fit needs most of the period).
                        if z - 0.4 * self.pitch < lo || z + 0.4 * self.pitch > hi {
                            continue;
                        }
                        if z < self.full.0 - 3.0 * self.pitch {
                            continue; // counterbore: no teeth
                        }
                        let crest = if z < self.full.0 || z > self.full.1 {
                            0.08
                        } else {
                            0.0
                        };
                        // By tooth (its crest at azimuth 0), so that a tooth is short all round.
                        let tooth_z = n as f64 * self.pitch;
                        let short = match self.short {
                            Some((a, b, dh)) if tooth_z >= a && tooth_z <= b => dh,
                            _ => 0.0,
                        };
                        w.tooth_z_mm.push(z - s_true + n_t.sample(&mut rng));
                        w.tooth_height_mm
                            .push((self.height)(z) + short - crest + n_h.sample(&mut rng));
                        w.tooth_crest_offset_mm.push(crest + n_h.sample(&mut rng));
                        let mut dev = n_h.sample(&mut rng) - 0.5 * short;
                        let mut zdev = z + 0.3;
                        if let Some((zd, ad, depth)) = self.dent {
                            let dphi = ((phi - ad + 180.0).rem_euclid(360.0) - 180.0).abs();
                            let r = 35.0 * dphi.to_radians();
                            let g = (-(r * r + (z - zd).powi(2)) / (2.0 * 1.0f64.powi(2))).exp();
                            if -depth * g < dev {
                                dev = -depth * g;
                                zdev = zd.clamp(z - 0.5 * self.pitch, z + 0.5 * self.pitch);
                            }
                        }
                        w.deviation_z_mm.push(zdev - s_true);
                        w.deviation_mm.push(dev);
                    }
                    walls.push(w);
                }
                for sec in 0..2u8 {
                    let z = s_true; // probe z = 0 at the frame's centre
                    if z < self.full.0 - 3.0 * self.pitch {
                        continue;
                    }
                    let ov = if sec == 0 { 0.5 } else { -0.5 } * self.ovality;
                    sections.push(SectionObs {
                        position: k as u32,
                        frame,
                        section: sec,
                        stage_mm: stage,
                        z_mm: 0.0,
                        pitch_diameter_mm: self.pd0 - self.taper * 1e-3 * z
                            + ov
                            + n_d.sample(&mut rng),
                        rms_um: 3.0,
                    });
                }
                frame += 1;
            }
        }
        (walls, sections)
    }
}

#[test]
fn without_noise_the_stitching_is_exact() {
    let mut s = Synth::clean();
    s.noise = (0.0, 0.0, 0.0);
    let (w, sec) = s.observe(1);
    let r = stitch(&w, &sec, &nominal(), &StitchOptions::default()).expect("stitched");
    assert!(!r.incomplete, "{:?}", r.notes);
    assert_eq!(r.figures.lead_1in.len(), 2, "{:?}", r.figures.lead_1in);
    for win in &r.figures.lead_1in {
        assert!(win.value.abs() < 1e-9, "{win:?}");
    }
    assert!((r.figures.taper_mm_per_m - 62.5).abs() < 1e-6);
    let mean_err = s.errors.iter().sum::<f64>() / s.errors.len() as f64;
    for (p, e) in r.registration.positions.iter().zip(&s.errors) {
        assert!((p.correction_mm - (e - mean_err)).abs() < 1e-9);
    }
    for (f, want) in [0.0, 4.0, -3.0, 2.0].iter().enumerate() {
        assert!((r.registration.face_offsets_um[f] - want).abs() < 1e-6);
    }
}

#[test]
fn a_clean_thread_stitches_to_zero_lead_error_and_its_taper() {
    let s = Synth::clean();
    let (w, sec) = s.observe(1);
    let r = stitch(&w, &sec, &nominal(), &StitchOptions::default()).expect("stitched");
    assert!(!r.incomplete, "{:?}", r.notes);
    assert!(r.figures.lead_1in.len() >= 2, "{:?}", r.figures.lead_1in);
    // With 1.5 um per crest the windows' uncertainty is within the 3 um target, and the
    // errors within their uncertainty.
    let u = r.uncertainty.lead_1in_mm;
    assert!(u > 0.0002 && u < 0.003, "{u}");
    for win in &r.figures.lead_1in {
        assert!(win.value.abs() < 4.0 * u, "lead window {win:?}, u {u}");
        assert!((win.z_to_mm - win.z_from_mm - 25.4).abs() < 0.01);
    }
    assert!(r.figures.cumulative_lead_error_mm.abs() < 0.005);
    assert!(
        (r.figures.taper_mm_per_m - 62.5).abs() < 0.15,
        "{}",
        r.figures.taper_mm_per_m
    );
    for win in &r.figures.taper_1in {
        assert!((win.value - 62.5).abs() < 0.5, "{win:?}");
    }
    // The registration found the stage's errors (the mean error is the gauge).
    let mean_err = s.errors.iter().sum::<f64>() / s.errors.len() as f64;
    for (p, e) in r.registration.positions.iter().zip(&s.errors) {
        assert!(
            (p.correction_mm - (e - mean_err)).abs() < 0.003,
            "position {}: {} vs {}",
            p.position,
            p.correction_mm,
            e - mean_err
        );
        assert!(p.registered && p.shared_teeth > 0);
    }
    assert!(r.registration.rms_um < 5.0, "{}", r.registration.rms_um);
    // Full-crest extent within one pitch.
    assert!(
        (r.figures.full_crest_from_mm - 4.0).abs() < 2.54,
        "{}",
        r.figures.full_crest_from_mm
    );
    let end = r.figures.full_crest_from_mm + r.figures.full_crest_length_mm;
    assert!((end - 62.0).abs() < 2.54 + 2.0, "{end}");
    let h = nominal().form.thread_height_mm();
    let rms_h = (r
        .figures
        .thread_height_mm
        .iter()
        .map(|t| (t.value - h).powi(2))
        .sum::<f64>()
        / r.figures.thread_height_mm.len() as f64)
        .sqrt();
    assert!(rms_h < 0.005, "{rms_h}");
    assert!(r.anomalies.is_empty(), "{:?}", r.anomalies);
    assert!(r.verdict.pass, "{:?}", r.verdict);
    assert!(r.figures.ovality_mm < 0.010);
}

#[test]
fn a_lead_drift_is_the_cumulative_error_and_fails_it_alone() {
    let mut s = Synth::clean();
    // +0.20 mm over the 58 mm of full crests: 0.088 mm/in... too much per inch for 10-round;
    // use a drift that fails cumulative (0.152 mm) but not per inch (0.076 mm/in).
    s.lead = |z| 0.16 * (z - 4.0) / 58.0;
    let (w, sec) = s.observe(2);
    let r = stitch(&w, &sec, &nominal(), &StitchOptions::default()).expect("stitched");
    let expect = 0.16 * r.figures.full_crest_length_mm / 58.0;
    assert!(
        (r.figures.cumulative_lead_error_mm - expect).abs() < 0.005,
        "{} vs {expect}",
        r.figures.cumulative_lead_error_mm
    );
    for win in &r.figures.lead_1in {
        assert!((win.value - 0.16 * 25.4 / 58.0).abs() < 0.003, "{win:?}");
    }
    let v = r.verdict;
    assert!(!v.lead_cumulative.expect("judged").pass);
    assert!(v.lead_1in.expect("judged").pass);
    assert!(v.taper.expect("judged").pass && v.height.expect("judged").pass);
    assert!(!v.pass);
}

#[test]
fn a_dent_is_found_and_located_and_nothing_else_is() {
    let mut s = Synth::clean();
    s.frames_per_position = 6;
    s.rotation_per_frame = 5.0;
    s.dent = Some((30.3, 150.0, 0.10));
    let (w, sec) = s.observe(3);
    let r = stitch(&w, &sec, &nominal(), &StitchOptions::default()).expect("stitched");
    assert_eq!(r.anomalies.len(), 1, "{:?}", r.anomalies);
    let a = r.anomalies[0];
    assert!((a.z_mm - 30.3).abs() < 1.0, "{a:?}");
    assert!(
        ((a.azimuth_deg - 150.0 + 180.0).rem_euclid(360.0) - 180.0).abs() < 10.0,
        "{a:?}"
    );
    assert!(a.depth_mm > 0.04, "{a:?}");
    assert!(!r.verdict.no_anomaly && !r.verdict.pass);
}

#[test]
fn teeth_short_all_round_fail_height_not_as_anomalies_and_a_dent_beside_them_is_still_found() {
    let mut s = Synth::clean();
    s.frames_per_position = 2;
    s.rotation_per_frame = 5.0;
    s.short = Some((29.0, 36.0, -0.15));
    let (w, sec) = s.observe(5);
    let r = stitch(&w, &sec, &nominal(), &StitchOptions::default()).expect("stitched");
    assert!(r.anomalies.is_empty(), "{:?}", r.anomalies);
    assert!(
        !r.verdict.height.expect("judged").pass,
        "the short teeth fail height"
    );
    assert!(
        r.notes.iter().any(|n| n.contains("seen all round")),
        "{:?}",
        r.notes
    );
    // A dent on one face well away from them is still a local anomaly.
    s.frames_per_position = 6;
    s.dent = Some((50.5, 150.0, 0.10));
    let (w, sec) = s.observe(5);
    let r = stitch(&w, &sec, &nominal(), &StitchOptions::default()).expect("stitched");
    assert_eq!(r.anomalies.len(), 1, "{:?}", r.anomalies);
    assert!(
        (r.anomalies[0].z_mm - 50.5).abs() < 1.0,
        "{:?}",
        r.anomalies
    );
}

#[test]
fn positions_that_do_not_overlap_are_named_and_the_rest_still_reported() {
    let mut s = Synth::clean();
    s.stages[5] += 14.0;
    s.stages[6] += 14.0;
    s.stages[7] += 14.0;
    s.full = (4.0, 76.0);
    let (w, sec) = s.observe(4);
    let r = stitch(&w, &sec, &nominal(), &StitchOptions::default()).expect("stitched");
    assert!(r.incomplete);
    assert!(
        r.notes
            .iter()
            .any(|n| n.contains("share no tooth") && n.contains('5')),
        "{:?}",
        r.notes
    );
    assert!(!r.figures.lead_1in.is_empty());
}

#[test]
fn a_stage_that_disagrees_with_the_teeth_is_reported_with_its_position() {
    let mut s = Synth::clean();
    s.errors[4] += 0.5; // a third of a pitch off the others, still inside the ambiguity
    let (w, sec) = s.observe(5);
    let r = stitch(&w, &sec, &nominal(), &StitchOptions::default()).expect("stitched");
    assert!(
        r.notes.iter().any(|n| n.starts_with("position 4:")),
        "{:?}",
        r.notes
    );
    // The registration still took it out of the result.
    for win in &r.figures.lead_1in {
        assert!(win.value.abs() < 0.004, "{win:?}");
    }
}

#[test]
fn a_missing_position_is_named() {
    let s = Synth::clean();
    let (w, sec) = s.observe(6);
    let w: Vec<WallObs> = w.into_iter().filter(|w| w.position != 3).collect();
    let opts = StitchOptions {
        expected_positions: Some(8),
        ..StitchOptions::default()
    };
    let r = stitch(&w, &sec, &nominal(), &opts).expect("stitched");
    assert!(r.incomplete);
    assert!(
        r.notes
            .iter()
            .any(|n| n.contains("position(s) 3 measured nothing")),
        "{:?}",
        r.notes
    );
}

#[test]
fn nothing_measured_is_an_error() {
    let e = stitch(&[], &[], &nominal(), &StitchOptions::default());
    assert!(matches!(e, Err(ConnectionError::TooLittle(_))));
}
