//! Single-frame accuracy against the digital twin's ground truth (reference rig, noise 2 DN,
//! speckle as the twin renders it, radial offset up to 0.5 mm, tilt up to 0.3 deg, 8-round and
//! 10-round), and deliberate errors caught as fail. A representative subset of the 20
//! captures runs here; the full 20-capture evaluation is `cargo bench --bench measure_eval`.

use crate::measure_common;
use measure_common::{params, render_and_measure};
use threadgauge::thread::spec::{ThreadErrors, ThreadForm};

#[test]
fn single_frame_mean_absolute_errors_meet_the_targets() {
    let cases = [
        (ThreadForm::Api10Rd, 0.0, 0.0, 11),
        (ThreadForm::Api10Rd, 0.5, 0.3, 12),
        (ThreadForm::Api8Rd, -0.3, 0.2, 13),
        (ThreadForm::Api8Rd, 0.4, -0.3, 14),
    ];
    let (mut ep, mut eh, mut et) = (0.0, 0.0, 0.0);
    for (form, off, tilt, seed) in cases {
        let m = render_and_measure(form, ThreadErrors::default(), off, tilt, seed, 1, 0.0);
        let p = params(&m.frames[0]);
        let (dp, dh, dt) = (
            p.pitch_mm - m.truth.pitch_mm,
            p.thread_height_mm - m.truth.thread_height_mm,
            p.taper_mm_per_m - m.truth.taper_mm_per_m,
        );
        eprintln!("{form:?} offset {off} tilt {tilt}: pitch {dp:+.5} mm, height {dh:+.5} mm, taper {dt:+.3} mm/m, failures {:?}", m.frames[0].failures);
        ep += dp.abs();
        eh += dh.abs();
        et += dt.abs();
    }
    let n = cases.len() as f64;
    let (ep, eh, et) = (ep / n, eh / n, et / n);
    eprintln!("MAE over {n} frames: pitch {ep:.5} mm, height {eh:.5} mm, taper {et:.3} mm/m");
    assert!(ep <= 0.002, "pitch MAE {ep} mm");
    assert!(eh <= 0.010, "height MAE {eh} mm");
    assert!(et <= 1.5, "taper MAE {et} mm/m");
}

#[test]
fn deliberate_errors_are_caught_as_fail() {
    let cases = [
        (
            "lead +0.10 mm/in",
            ThreadErrors {
                lead_error_mm_per_in: 0.10,
                ..Default::default()
            },
        ),
        (
            "taper +8 mm/m",
            ThreadErrors {
                taper_error_mm_per_m: 8.0,
                ..Default::default()
            },
        ),
        (
            "height -0.15 mm",
            ThreadErrors {
                height_error_mm: -0.15,
                ..Default::default()
            },
        ),
    ];
    for (i, (name, errors)) in cases.into_iter().enumerate() {
        let m = render_and_measure(ThreadForm::Api10Rd, errors, 0.2, 0.1, 40 + i as u64, 1, 0.0);
        let v = params(&m.frames[0]).verdict;
        eprintln!("{name}: {v:?}");
        assert!(!v.pass, "{name} passed: {v:?}");
        match i {
            0 => assert!(
                !v.lead.pass && v.height.pass && v.taper.pass,
                "{name}: {v:?}"
            ),
            1 => assert!(
                !v.taper.pass && v.lead.pass && v.height.pass,
                "{name}: {v:?}"
            ),
            _ => assert!(
                !v.height.pass && v.lead.pass && v.taper.pass,
                "{name}: {v:?}"
            ),
        }
    }
}
