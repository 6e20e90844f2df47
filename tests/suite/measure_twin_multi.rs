//! 8-frame captures with the probe turned 5 deg between frames: the combined result beats
//! the single frame (height <= 0.005 mm, taper <= 0.5 mm/m against the twin's truth).
//! The wider evaluation (12 captures) is `cargo bench --bench measure_eval -- multi`.

use crate::measure_common;
use measure_common::{params, render_and_measure};
use threadgauge::thread::params::ThreadNominal;
use threadgauge::thread::spec::{ThreadErrors, ThreadForm};

/// Renders and measures one 8-frame capture, combines it and checks the targets.
fn check_eight_frames(form: ThreadForm, offset_mm: f64, tilt_deg: f64, seed: u64) {
    let m = render_and_measure(
        form,
        ThreadErrors::default(),
        offset_mm,
        tilt_deg,
        seed,
        8,
        5.0,
    );
    let results: Vec<_> = m.frames.iter().map(|f| Some(params(f).clone())).collect();
    let nominal = ThreadNominal::from_spec(form.spec());
    let s = threadgauge::thread::params::combine_frames(&results, &nominal).expect("summary");
    let dh = s.thread_height.value - m.truth.thread_height_mm;
    let dt = s.taper.value - m.truth.taper_mm_per_m;
    let dp = s.pitch.value - m.truth.pitch_mm;
    eprintln!(
        "{form:?} seed {seed}, 8 frames ({} used): pitch {dp:+.5} mm (u {:.5}), height {dh:+.5} mm (u {:.5}, spread {:.5}), taper {dt:+.3} mm/m (u {:.3}, spread {:.3}), rejected {:?}",
        s.used, s.pitch.u, s.thread_height.u, s.thread_height.spread, s.taper.u, s.taper.spread, s.rejected
    );
    for (i, f) in m.frames.iter().enumerate() {
        let p = params(f);
        eprintln!(
            "  frame {i}: height {:+.5} (u {:.5}), taper {:+.3} (u {:.3})",
            p.thread_height_mm - m.truth.thread_height_mm,
            p.u_thread_height_mm,
            p.taper_mm_per_m - m.truth.taper_mm_per_m,
            p.u_taper_mm_per_m
        );
    }
    assert_eq!(s.measured, 8);
    assert!(dh.abs() <= 0.005, "height error {dh} mm");
    assert!(dt.abs() <= 0.5, "taper error {dt} mm/m");
    assert!(dp.abs() <= 0.002, "pitch error {dp} mm");
    assert!(s.verdict.pass);
}

#[test]
fn eight_frames_turned_5_deg_combine_to_the_targets() {
    check_eight_frames(ThreadForm::Api10Rd, 0.3, 0.2, 21);
}

#[test]
fn eight_frames_of_an_8_round_thread_combine_to_the_targets() {
    check_eight_frames(ThreadForm::Api8Rd, -0.4, -0.25, 22);
}
