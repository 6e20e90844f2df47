//! An 8-frame capture with the probe turned 5 deg between frames: the combined result beats
//! the single frame (height <= 0.005 mm, taper <= 0.5 mm/m against the twin's truth).

mod measure_common;
use measure_common::{params, render_and_measure};
use threadgauge::thread::params::ThreadNominal;
use threadgauge::thread::spec::{ThreadErrors, ThreadForm};

#[test]
fn eight_frames_turned_5_deg_combine_to_the_targets() {
    let m = render_and_measure(
        ThreadForm::Api10Rd,
        ThreadErrors::default(),
        0.3,
        0.2,
        21,
        8,
        5.0,
    );
    let results: Vec<_> = m.frames.iter().map(|f| Some(params(f).clone())).collect();
    let nominal = ThreadNominal::from_spec(ThreadForm::Api10Rd.spec());
    let s = threadgauge::cli::measure::summarize(&results, &nominal).expect("summary");
    let dh = s.thread_height_mm.0 - m.truth.thread_height_mm;
    let dt = s.taper_mm_per_m.0 - m.truth.taper_mm_per_m;
    let dp = s.pitch_mm.0 - m.truth.pitch_mm;
    eprintln!("8 frames: pitch {dp:+.5} mm, height {dh:+.5} mm (spread {:.5}), taper {dt:+.3} mm/m (spread {:.3})", s.thread_height_mm.1, s.taper_mm_per_m.1);
    assert_eq!(s.measured, 8);
    assert!(dh.abs() <= 0.005, "height error {dh} mm");
    assert!(dt.abs() <= 0.5, "taper error {dt} mm/m");
    assert!(dp.abs() <= 0.002, "pitch error {dp} mm");
    assert!(s.verdict.pass);
}
