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
    let s = threadgauge::thread::params::combine_frames(&results, &nominal).expect("summary");
    let dh = s.thread_height.value - m.truth.thread_height_mm;
    let dt = s.taper.value - m.truth.taper_mm_per_m;
    let dp = s.pitch.value - m.truth.pitch_mm;
    eprintln!(
        "8 frames ({} used): pitch {dp:+.5} mm (u {:.5}), height {dh:+.5} mm (u {:.5}, spread {:.5}), taper {dt:+.3} mm/m (u {:.3}, spread {:.3}), rejected {:?}",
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
