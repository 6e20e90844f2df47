//! Checkerboard detection and calibration on real photographs (OpenCV's stereo sample set,
//! 9x6 inner corners, 640x480), compared with OpenCV's calibrateCamera (docs/calibration.md).

use nalgebra::Point2;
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

fn board() -> Target {
    Target::Checkerboard(Checkerboard {
        cols: 9,
        rows: 6,
        square_mm: 30.0,
        accuracy_um: None,
    })
}

fn views(side: &str) -> Vec<View> {
    let obj = board().object_points();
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

/// OpenCV's corners and calibrateCamera results on the same images (findChessboardCorners +
/// cornerSubPix half-window 8, default model), written by
/// `python3 benches/peer/calib_opencv.py --save-corners tests/data/calib_opencv_corners.json`.
#[derive(serde::Deserialize)]
struct Peer {
    opencv: String,
    cameras: std::collections::BTreeMap<String, PeerCamera>,
}

#[derive(serde::Deserialize)]
struct PeerCamera {
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    rms_px: f64,
    images_used: Vec<String>,
    corners: Vec<Vec<[f64; 2]>>,
}

fn peer() -> &'static Peer {
    static P: OnceLock<Peer> = OnceLock::new();
    P.get_or_init(|| {
        let p = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/data/calib_opencv_corners.json"
        );
        let text = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{p}: {e}"));
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("{p}: {e}"))
    })
}

fn peer_camera(side: &str) -> &'static PeerCamera {
    peer()
        .cameras
        .get(side)
        .unwrap_or_else(|| panic!("fixture has no `{side}` camera"))
}

fn both() -> &'static (Vec<View>, Vec<View>) {
    static V: OnceLock<(Vec<View>, Vec<View>)> = OnceLock::new();
    V.get_or_init(|| (views("left"), views("right")))
}

/// Our solver on `v`, against OpenCV's result; `rms_band` = (lowest, highest) allowed ratio of
/// our RMS to OpenCV's.
fn compare(v: &[View], side: &str, what: &str, rms_band: (f64, f64)) {
    let pc = peer_camera(side);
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
        "{side} ({what}): fx {:.2} fy {:.2} cx {:.2} cy {:.2} rms {:.4} | OpenCV {}: fx {:.2} fy {:.2} cx {:.2} cy {:.2} rms {:.4}",
        k.fx, k.fy, k.cx, k.cy, cal.rms_px, peer().opencv, pc.fx, pc.fy, pc.cx, pc.cy, pc.rms_px
    );
    assert!(
        (k.fx / pc.fx - 1.0).abs() < 0.005,
        "{side} fx {} vs OpenCV {}",
        k.fx,
        pc.fx
    );
    assert!(
        (k.fy / pc.fy - 1.0).abs() < 0.005,
        "{side} fy {} vs OpenCV {}",
        k.fy,
        pc.fy
    );
    assert!(
        (k.cx - pc.cx).abs() < 2.0,
        "{side} cx {} vs OpenCV {}",
        k.cx,
        pc.cx
    );
    assert!(
        (k.cy - pc.cy).abs() < 2.0,
        "{side} cy {} vs OpenCV {}",
        k.cy,
        pc.cy
    );
    let ratio = cal.rms_px / pc.rms_px;
    assert!(
        ratio > rms_band.0 && ratio < rms_band.1,
        "{side} rms {} vs OpenCV {} (ratio {ratio}, allowed {rms_band:?})",
        cal.rms_px,
        pc.rms_px
    );
}

/// OpenCV's corners of one camera as views (its order: row-major, as our target points).
fn peer_views(side: &str) -> Vec<View> {
    let obj = board().object_points();
    let p = peer_camera(side);
    p.images_used
        .iter()
        .zip(&p.corners)
        .map(|(n, c)| View {
            name: n.clone(),
            image_points: c.iter().map(|q| Point2::new(q[0], q[1])).collect(),
            object_points: obj.clone(),
        })
        .collect()
}

#[test]
fn solver_on_opencv_corners_agrees_with_opencv() {
    // Identical corners: the solvers alone, within the bounds (RMS within 10 %).
    for side in ["left", "right"] {
        compare(&peer_views(side), side, "OpenCV's corners", (0.9, 1.1));
    }
}

#[test]
fn left_camera_agrees_with_opencv() {
    // Own detector: its corners are closer to the true ones than cornerSubPix's (see
    // docs/calibration.md), so the RMS may be lower, never more than 10 % higher.
    compare(&both().0, "left", "own corners", (0.5, 1.1));
}

#[test]
fn right_camera_agrees_with_opencv() {
    compare(&both().1, "right", "own corners", (0.5, 1.1));
}

#[test]
fn own_corners_match_opencvs() {
    for (side, ours) in [("left", &both().0), ("right", &both().1)] {
        let theirs = peer_views(side);
        let (mut s2, mut n, mut mx, mut far) = (0.0, 0usize, 0.0f64, 0usize);
        let mut worst = (0.0f64, String::new(), 0usize);
        for t in &theirs {
            let o = ours
                .iter()
                .find(|v| v.name == t.name)
                .unwrap_or_else(|| panic!("{side}: {} not detected by us", t.name));
            // Either feature order (OpenCV may start from the opposite corner).
            let fwd: f64 = o
                .image_points
                .iter()
                .zip(&t.image_points)
                .map(|(a, b)| (a - b).norm())
                .sum();
            let rev: f64 = o
                .image_points
                .iter()
                .rev()
                .zip(&t.image_points)
                .map(|(a, b)| (a - b).norm())
                .sum();
            let pts: Vec<_> = if fwd <= rev {
                o.image_points.clone()
            } else {
                o.image_points.iter().rev().copied().collect()
            };
            for (i, (a, b)) in pts.iter().zip(&t.image_points).enumerate() {
                let d = (a - b).norm();
                if d > worst.0 {
                    worst = (d, t.name.clone(), i);
                }
                if d > 1.0 {
                    // Counted apart: OpenCV's cornerSubPix misses right02.jpg's corners 0 and 18
                    // (its own reprojection errors there are 2.67 and 1.44 px, the only ones
                    // above 0.8 px in all 26 images; docs/calibration.md).
                    far += 1;
                    continue;
                }
                s2 += d * d;
                n += 1;
                mx = mx.max(d);
            }
        }
        let rms = (s2 / n as f64).sqrt();
        eprintln!("{side}: own vs OpenCV corners over {n}: rms {rms:.4} px, max {mx:.4} px (corner {} of {}), {far} corners apart by > 1 px", worst.2, worst.1);
        assert!(n + far == 13 * 54, "{side}: {} corners compared", n + far);
        assert!(far <= 2, "{side}: {far} corners differ by more than 1 px");
        assert!(rms < 0.15, "{side}: rms {rms} px");
    }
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
