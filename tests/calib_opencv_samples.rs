//! Checkerboard detection and calibration on real photographs (OpenCV's stereo sample set,
//! 9x6 inner corners, 640x480), compared with OpenCV's calibrateCamera (docs/calibration.md).

use std::sync::OnceLock;
use threadgauge::calib::camera::{calibrate_camera, SolveOptions, View};
use threadgauge::calib::detect::checkerboard::{detect_checkerboard, CheckerboardOptions};
use threadgauge::calib::detect::GreyImage;
use threadgauge::calib::stereo::{calibrate_stereo, StereoView};
use threadgauge::calib::target::{Checkerboard, Target};

const DIR: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../shared/reference-data/opencv-samples"
);
const IDS: [u32; 13] = [1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 12, 13, 14];

fn load(side: &str, i: u32) -> GreyImage {
    let p = std::path::PathBuf::from(format!("{DIR}/{side}{i:02}.jpg"));
    GreyImage::load(&p)
        .unwrap_or_else(|e| panic!("reference image missing ({e}): needs ../shared/reference-data"))
}

fn views(side: &str) -> Vec<View> {
    let target = Target::Checkerboard(Checkerboard {
        cols: 9,
        rows: 6,
        square_mm: 30.0,
        accuracy_um: None,
    });
    let obj = target.object_points();
    let mut out = Vec::new();
    for i in IDS {
        let img = load(side, i);
        match detect_checkerboard(&img, 9, 6, &CheckerboardOptions::default()) {
            Ok(d) => out.push(View {
                name: format!("{side}{i:02}.jpg"),
                image_points: d.points,
                object_points: obj.clone(),
            }),
            Err(e) => eprintln!("{side}{i:02}: {e}"),
        }
    }
    out
}

/// OpenCV 5.1.0 calibrateCamera on the same images (findChessboardCorners + cornerSubPix with
/// half-window 8, default model), from `python3 benches/peer/calib_opencv.py`; docs/calibration.md.
/// (fx, fy, cx, cy, rms_px)
const OPENCV_LEFT: (f64, f64, f64, f64, f64) = (532.99, 533.11, 342.23, 233.96, 0.1797);
const OPENCV_RIGHT: (f64, f64, f64, f64, f64) = (537.74, 537.23, 327.72, 249.14, 0.2224);

fn both() -> &'static (Vec<View>, Vec<View>) {
    static V: OnceLock<(Vec<View>, Vec<View>)> = OnceLock::new();
    V.get_or_init(|| (views("left"), views("right")))
}

fn compare(v: &[View], peer: (f64, f64, f64, f64, f64), side: &str) {
    assert_eq!(
        v.len(),
        13,
        "{side}: board detected in {} of 13 images",
        v.len()
    );
    let cal = calibrate_camera(
        v,
        [640, 480],
        [319.5, 239.5],
        &SolveOptions::brown_conrady(),
    )
    .expect("calib");
    let k = cal.intrinsics;
    eprintln!(
        "{side}: fx {:.2} fy {:.2} cx {:.2} cy {:.2} dist {:?} rms {:.4}",
        k.fx, k.fy, k.cx, k.cy, k.dist, cal.rms_px
    );
    assert!(
        (k.fx / peer.0 - 1.0).abs() < 0.005,
        "{side} fx {} vs OpenCV {}",
        k.fx,
        peer.0
    );
    assert!(
        (k.fy / peer.1 - 1.0).abs() < 0.005,
        "{side} fy {} vs OpenCV {}",
        k.fy,
        peer.1
    );
    assert!(
        (k.cx - peer.2).abs() < 2.0,
        "{side} cx {} vs OpenCV {}",
        k.cx,
        peer.2
    );
    assert!(
        (k.cy - peer.3).abs() < 2.0,
        "{side} cy {} vs OpenCV {}",
        k.cy,
        peer.3
    );
    // Our corners may be sharper than OpenCV's (right camera: 0.184 vs 0.222 px): the RMS must
    // not be more than 10 % worse than OpenCV's (docs/calibration.md).
    assert!(
        cal.rms_px < 1.10 * peer.4,
        "{side} rms {} vs OpenCV {}",
        cal.rms_px,
        peer.4
    );
    assert!(
        cal.rms_px > 0.5 * peer.4,
        "{side} rms {} implausibly below OpenCV {}",
        cal.rms_px,
        peer.4
    );
}

#[test]
fn left_camera_agrees_with_opencv() {
    compare(&both().0, OPENCV_LEFT, "left");
}

#[test]
fn right_camera_agrees_with_opencv() {
    compare(&both().1, OPENCV_RIGHT, "right");
}

#[test]
fn stereo_pair_is_consistent() {
    let (l, r) = both();
    let sv: Vec<StereoView> = l
        .iter()
        .zip(r)
        .map(|(a, b)| StereoView {
            name: a.name.clone(),
            left: a.image_points.clone(),
            right: b.image_points.clone(),
            object_points: a.object_points.clone(),
        })
        .collect();
    let s = calibrate_stereo(
        &sv,
        [640, 480],
        [[319.5, 239.5]; 2],
        &SolveOptions::brown_conrady(),
    )
    .expect("stereo");
    let t = s.right_from_left.t();
    eprintln!(
        "stereo: T {t:?} baseline {:.3} mm rms {:.4} px, std {:?}",
        s.baseline_mm, s.rms_px, s.pose_std_devs
    );
    // The cameras sit side by side: T mostly along -x (right camera to the right of the left one).
    assert!(t.x.abs() > 5.0 * t.y.abs().max(t.z.abs()), "T {t:?}");
    assert!(s.rms_px < 0.5, "rms {}", s.rms_px);
    // Epipolar constraint on undistorted corners of the first view.
    let v = &sv[0];
    for (pl, pr) in v.left.iter().zip(&v.right).take(10) {
        let (xl, yl) = s.left.undistort_pixel(pl.x, pl.y);
        let (xr, yr) = s.right.undistort_pixel(pr.x, pr.y);
        let e = nalgebra::Vector3::new(xr, yr, 1.0)
            .dot(&(s.essential / s.baseline_mm * nalgebra::Vector3::new(xl, yl, 1.0)));
        assert!(e.abs() < 2e-3, "epipolar residual {e}");
    }
}

#[test]
fn partial_and_wrong_size_boards_are_rejected_cleanly() {
    let img = load("left", 1);
    let e =
        detect_checkerboard(&img, 9, 7, &CheckerboardOptions::default()).expect_err("wrong size");
    assert!(e.to_string().contains("expected 9x7"), "{e}");
    let half = img.crop_columns(0, 330);
    let e = detect_checkerboard(&half, 9, 6, &CheckerboardOptions::default()).expect_err("partial");
    eprintln!("partial: {e}");
    assert!(e.to_string().contains("expected 9x6"), "{e}");
}
