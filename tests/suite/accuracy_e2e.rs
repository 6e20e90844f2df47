//! Accuracy as an instrument (issue 11, section 4): the twin's lens from the rig (speckle grain,
//! diffraction and defocus at f/4 and f/8), the junction zone following the measured line
//! width, and the per-frame calibration self-check (a wrong lens distortion flagged on every
//! frame, the right calibration on none).

use crate::measure_common;

use measure_common::reference_rig;
use threadgauge::base::rig::Rig;
use threadgauge::optics::true_calibration;
use threadgauge::sim::{SimOptions, Simulator};
use threadgauge::thread::params::ThreadNominal;
use threadgauge::thread::spec::{InternalThread, PipeSize, ThreadErrors, ThreadForm};
use threadgauge::vision::pipeline::{FrameResult, Pipeline, PipelineOptions};

fn rig_at(f_number: f64) -> Rig {
    let mut rig = reference_rig(0.0, 0.0);
    rig.camera.f_number = f_number;
    rig
}

fn sim(rig: &Rig, opts: SimOptions) -> Simulator {
    let thread = InternalThread::new(
        ThreadForm::Api10Rd,
        PipeSize::Tubing2_7_8,
        ThreadErrors::default(),
    )
    .expect("thread");
    Simulator::new(rig, thread, opts).expect("simulator")
}

fn errors(sim: &Simulator, r: &FrameResult) -> (f64, f64, f64) {
    let p = r
        .params
        .as_ref()
        .unwrap_or_else(|| panic!("frame not measured: {:?}", r.failures));
    let t = sim.truth(Vec::new());
    (
        (p.pitch_mm - t.pitch_mm) * 1e3,
        (p.thread_height_mm - t.thread_height_mm) * 1e3,
        p.taper_mm_per_m - t.taper_mm_per_m,
    )
}

#[test]
fn the_twin_takes_grain_and_blur_from_the_lens() {
    for (n, grain) in [(4.0, 1.273), (8.0, 2.546)] {
        let s = sim(&rig_at(n), SimOptions::default());
        let lens = s.lens();
        assert!(
            (lens.speckle_grain_px - grain).abs() < 0.01,
            "f/{n}: {lens:?}"
        );
        assert!(lens.focus_distance_mm > 50.0 && lens.focus_distance_mm < 200.0);
        // In focus only diffraction; 5 mm off focus, defocus adds (more at f/4).
        let at_focus = s.blur_sigma_px(lens.focus_distance_mm);
        assert!((at_focus - lens.diffraction_sigma_px).abs() < 1e-12);
        assert!(s.blur_sigma_px(lens.focus_distance_mm + 5.0) > at_focus);
    }
    let s4 = sim(&rig_at(4.0), SimOptions::default());
    let s8 = sim(&rig_at(8.0), SimOptions::default());
    let off = |s: &Simulator| s.blur_sigma_px(s.lens().focus_distance_mm + 8.0);
    assert!(off(&s4) > off(&s8), "f/4 has the shallower depth of field");
    // An explicit override replaces the lens.
    let fixed = sim(
        &rig_at(8.0),
        SimOptions {
            speckle_grain_px: Some(1.5),
            blur_sigma_px: Some(0.5),
            ..SimOptions::default()
        },
    );
    assert_eq!(fixed.lens().speckle_grain_px, 1.5);
    assert_eq!(fixed.blur_sigma_px(500.0), 0.5);
}

/// Height error of one noise-free frame (um) with the width-derived correction and with the
/// constant junction zone of before (no level correction).
fn height_errors(rig: &Rig, opts: SimOptions) -> (f64, f64, FrameResult) {
    let s = sim(rig, opts);
    let (img, _) = s.render_frame(0, true);
    let nominal = ThreadNominal::from_spec(ThreadForm::Api10Rd.spec());
    let cal = true_calibration(rig);
    let run = |jx: Option<f64>| {
        let mut pipe = Pipeline::new(
            &cal,
            rig,
            &nominal,
            PipelineOptions {
                junction_exclusion_mm: jx,
                ..PipelineOptions::default()
            },
        )
        .expect("pipeline");
        pipe.measure_frame(&img).expect("frame")
    };
    let (with, without) = (run(None), run(Some(0.15)));
    (errors(&s, &with).1, errors(&s, &without).1, with)
}

#[test]
fn the_height_correction_follows_the_measured_line_width_at_f4_and_f8() {
    // The lens's own blur at f/4 and f/8, and a wide blur that widens the line by half.
    let cases = [
        ("f/4", rig_at(4.0), SimOptions::noise_free(3)),
        ("f/8", rig_at(8.0), SimOptions::noise_free(3)),
        (
            "f/8, blur 1.2 px",
            rig_at(8.0),
            SimOptions {
                blur_sigma_px: Some(1.2),
                ..SimOptions::noise_free(3)
            },
        ),
    ];
    let mut widths = Vec::new();
    for (name, rig, opts) in cases {
        let (corrected, constant, r) = height_errors(&rig, opts);
        eprintln!(
            "{name}: width {:.2} px, zone {:.3} mm, blur {:.1} um: height error {corrected:+.2} um \
             (constant zone, no level correction: {constant:+.2} um)",
            r.measured_line_width_px, r.junction_exclusion_mm, r.line_smoothing_um
        );
        // Noise-free: what is left is the correction's own error.
        assert!(corrected.abs() < 1.0, "{name}: height error {corrected} um");
        widths.push((r.measured_line_width_px, constant));
    }
    // The wide line: the constant correction is several micrometres low, the measured width
    // says why (and the zone grew with it).
    let (w_wide, constant_wide) = widths[2];
    assert!(w_wide > 1.3 * widths[1].0, "widths {widths:?}");
    assert!(
        constant_wide < -4.0,
        "constant-zone height error {constant_wide} um"
    );
}

#[test]
fn a_wrong_lens_distortion_is_flagged_on_every_frame_and_the_right_one_on_none() {
    let nominal = ThreadNominal::from_spec(ThreadForm::Api10Rd.spec());
    let mut flagged = 0;
    let mut frames = 0;
    let mut taper_moves = Vec::new();
    for (off, tilt, seed) in [(0.0, 0.0, 41), (0.5, 0.2, 42), (1.0, -0.3, 43)] {
        let mut rig = reference_rig(off, tilt);
        rig.camera.f_number = 8.0;
        let s = sim(
            &rig,
            SimOptions {
                seed,
                rotate_deg_per_frame: 5.0,
                ..SimOptions::default()
            },
        );
        let right = true_calibration(&rig);
        // k1 off by 0.052 (shared lens): taper moves by about 11 mm/m.
        let mut wrong = right.clone();
        wrong.left.intrinsics.dist[0] += 0.052;
        wrong.right.intrinsics.dist[0] += 0.052;
        let mut pr = Pipeline::new(&right, &rig, &nominal, PipelineOptions::default()).expect("p");
        let mut pw = Pipeline::new(&wrong, &rig, &nominal, PipelineOptions::default()).expect("p");
        for seq in 0..2 {
            let (img, _) = s.render_frame(seq, true);
            let (a, b) = (
                pr.measure_frame(&img).expect("f"),
                pw.measure_frame(&img).expect("f"),
            );
            frames += 1;
            eprintln!(
                "offset {off} tilt {tilt} frame {seq}: right {:?}\n  wrong {:?}",
                a.calibration, b.calibration
            );
            assert_eq!(a.calibration.faces, 4);
            assert!(
                !a.calibration.suspect,
                "right calibration flagged: {:?}",
                a.calibration
            );
            assert!(
                b.calibration.suspect,
                "wrong distortion not flagged: {:?}",
                b.calibration
            );
            assert!(b.calibration.plane_residual_um > 2.0 * a.calibration.plane_residual_um);
            flagged += b.calibration.suspect as usize;
            let (ea, eb) = (errors(&s, &a), errors(&s, &b));
            taper_moves.push(eb.2 - ea.2);
        }
    }
    assert_eq!(flagged, frames);
    let mean = taper_moves.iter().sum::<f64>() / taper_moves.len() as f64;
    eprintln!("taper moved by {mean:.1} mm/m on average ({taper_moves:?})");
    assert!(
        mean > 8.0,
        "the wrong distortion moved taper by {mean} mm/m only"
    );
}
