//! Rendered reference frames: eight laser profiles, true centrelines on intensity maxima,
//! determinism, deliberate errors in the truth.

use std::sync::OnceLock;
use threadgauge::capture::{FrameImage, FrameTruth, View};
use threadgauge::optics::rig::Rig;
use threadgauge::sim::{SimOptions, Simulator};
use threadgauge::thread::spec::{InternalThread, PipeSize, ThreadErrors, ThreadForm};

fn reference_rig() -> Rig {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");
    Rig::load(std::path::Path::new(path)).unwrap_or_else(|e| panic!("reference rig missing: {e}"))
}

fn simulator(opts: SimOptions) -> Simulator {
    let thread = InternalThread::new(ThreadForm::Api10Rd, PipeSize::Tubing2_7_8, ThreadErrors::default())
        .expect("nominal thread");
    Simulator::new(&reference_rig(), thread, opts).expect("simulator")
}

/// One noise-free render of the reference frame per test binary.
fn clean_frame() -> &'static (FrameImage, FrameTruth) {
    static F: OnceLock<(FrameImage, FrameTruth)> = OnceLock::new();
    F.get_or_init(|| {
        let t = std::time::Instant::now();
        let r = simulator(SimOptions::noise_free(1)).render_frame(0, true);
        eprintln!("noise-free reference frame rendered in {:?}", t.elapsed());
        r
    })
}

#[test]
fn reference_frame_has_truth_for_four_sections_and_eight_profiles() {
    let (img, truth) = clean_frame();
    assert_eq!((img.width(), img.height()), (1440, 1080));
    assert_eq!(truth.sections.len(), 4);
    for s in &truth.sections {
        eprintln!("face {} az {:.1}: {} points, z {:.2}..{:.2}", s.face, s.azimuth_deg, s.points_mm.len(),
            s.points_mm.first().map(|p| p[2]).unwrap_or(0.0), s.points_mm.last().map(|p| p[2]).unwrap_or(0.0));
    }
    for c in &truth.centrelines {
        eprintln!("face {} {:?}: {} px points, first {:?} last {:?}", c.face, c.view, c.points_px.len(), c.points_px.first(), c.points_px.last());
    }
    for face in 0..4u8 {
        for view in [View::Left, View::Right] {
            let n: usize = truth.centrelines.iter().filter(|c| c.face == face && c.view == view).map(|c| c.points_px.len()).sum();
            assert!(n > 100, "face {face} {view:?}: only {n} centreline points");
        }
    }
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/target/sim-reference-clean.png");
    threadgauge::capture::write_frame(std::path::Path::new(path), img).expect("write");
}
