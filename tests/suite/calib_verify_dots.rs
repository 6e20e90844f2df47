//! The dot-target check (paper Fig. 15) on the twin: rendered dot-grid views of the reference
//! rig, reconstructed with the twin's true calibration, every grid-adjacent distance vs nominal.
//! (With a calibration solved from rendered checkerboards: tests/suite/calib_twin.rs and
//! calib/reference/README.md.)

use crate::calib_common;

use threadgauge::calib::{verify, workflow};
use threadgauge::optics::true_calibration;

const RIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");

#[test]
fn dot_distances_match_nominal_with_the_true_calibration() {
    let rig =
        threadgauge::optics::load_rig(std::path::Path::new(RIG)).expect("hw/rigs/reference.toml");
    let dir = tempfile::tempdir().expect("tempdir");
    // Verification views: tilted 10-25 deg (the calibration views go to 45).
    let cap = calib_common::render_dots(&rig, 8, 21, 500, dir.path());
    let rep = calib_common::check_dots(&cap, &true_calibration(&rig), "true calibration");
    let png = dir.path().join("hist.png");
    verify::histogram_png(&rep.errors_um, &png).expect("histogram");
    assert!(image::open(&png).is_ok());
}

#[test]
fn a_checkerboard_capture_is_refused_by_verify() {
    let rig = threadgauge::optics::load_rig(std::path::Path::new(RIG)).expect("rig");
    let dots = calib_common::dot_grid();
    let set = workflow::ImageSet {
        dir: "blank".into(),
        names: vec!["blank.png".into()],
        images: vec![threadgauge::calib::detect::GreyImage::new(
            64,
            48,
            vec![128.0; 64 * 48],
        )],
        target: None,
        rig: None,
        size: [64, 48],
        unreadable: Vec::new(),
    };
    let e = verify::verify_dots(&set, &dots, &true_calibration(&rig)).expect_err("no dots");
    assert!(e.to_string().contains("none of 1 images"), "{e}");
}
