//! Calibration on the digital twin: rendered checkerboard captures of the reference rig
//! (20 poses, 1 DN noise) solved with --split-halves (both virtual cameras share the real
//! lens's intrinsics), against the twin's true calibration and the true corner positions.

use crate::calib_common;

use std::sync::OnceLock;
use std::time::Instant;
use threadgauge::base::rig::Rig;
use threadgauge::base::Calibration;
use threadgauge::base::View;
use threadgauge::calib::camera::SolveOptions;
use threadgauge::calib::stereo::StereoView;
use threadgauge::calib::target::{Checkerboard, Target};
use threadgauge::calib::workflow;
use threadgauge::optics::{true_calibration, Probe};
use threadgauge::sim::target::{calibration_poses, render_target_capture, TargetRenderOptions};

const RIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");

fn rig() -> Rig {
    threadgauge::optics::load_rig(std::path::Path::new(RIG)).expect("hw/rigs/reference.toml")
}

fn board() -> Target {
    Target::Checkerboard(Checkerboard {
        cols: 9,
        rows: 13,
        square_mm: 1.8,
        accuracy_um: Some(1.0),
    })
}

struct Solved {
    cal: Calibration,
    rms_px: f64,
    /// 1-sigma of (cx, cy) from the joint solve, pixels.
    centre_std: [f64; 2],
    /// RMS and max distance of the detected corners from the true ones, pixels.
    corner_error_px: (f64, f64),
    _dir: tempfile::TempDir,
}

/// RMS and max distance of detected corners from the projections of the true target corners
/// (either feature order: a 9x13 board looks the same turned by half a turn).
fn corner_error(
    probe: &Probe,
    target: &Target,
    poses: &[threadgauge::base::RigidTransform],
    names: &[String],
    pairs: &[StereoView],
) -> (f64, f64) {
    let obj = target.object_points();
    let (mut s2, mut n, mut mx) = (0.0, 0usize, 0.0f64);
    for p in pairs {
        let k = names
            .iter()
            .position(|x| *x == p.name)
            .expect("pair name is a frame");
        for (det, view) in [(&p.left, View::Left), (&p.right, View::Right)] {
            let truth: Vec<_> = obj
                .iter()
                .map(|o| {
                    probe
                        .project(&poses[k].apply(o), view, None)
                        .expect("corner visible")
                })
                .collect();
            let fwd: Vec<f64> = det
                .iter()
                .zip(&truth)
                .map(|(a, b)| (a - b).norm())
                .collect();
            let rev: Vec<f64> = det
                .iter()
                .rev()
                .zip(&truth)
                .map(|(a, b)| (a - b).norm())
                .collect();
            let e = if fwd.iter().sum::<f64>() < rev.iter().sum::<f64>() {
                fwd
            } else {
                rev
            };
            for d in e {
                s2 += d * d;
                n += 1;
                mx = mx.max(d);
            }
        }
    }
    ((s2 / n as f64).sqrt(), mx)
}

fn solved() -> &'static Solved {
    static S: OnceLock<Solved> = OnceLock::new();
    S.get_or_init(|| {
        let rig = rig();
        let probe = Probe::new(&rig);
        let target = board();
        let poses = calibration_poses(&probe, &target, 20, 7);
        let dir = tempfile::tempdir().expect("tempdir");
        let cap = dir.path().join("cb");
        let t0 = Instant::now();
        render_target_capture(
            &rig,
            &target,
            &poses,
            &TargetRenderOptions::default(),
            100,
            &cap,
        )
        .expect("render");
        eprintln!("render {:.1} s", t0.elapsed().as_secs_f64());
        let t0 = Instant::now();
        let set = workflow::load_image_set(&cap).expect("load");
        let t = set.target.clone().expect("manifest records the target");
        let cols = workflow::split_columns(&rig);
        let (st, pairs, rejected) = workflow::solve_stereo(
            (&set, Some(cols.0)),
            (&set, Some(cols.1)),
            &t,
            &SolveOptions::brown_conrady()
                .fix(&["p1", "p2", "k3"])
                .expect("model")
                .shared(true),
        )
        .expect("solve");
        eprintln!(
            "std {:?} pose {:?}",
            st.intrinsic_std_devs[0], st.pose_std_devs
        );
        eprintln!(
            "pairs {} rejected {:?}; detect+solve {:.1} s",
            pairs.len(),
            rejected,
            t0.elapsed().as_secs_f64()
        );
        let cal = workflow::build_calibration(&st, set.size, cols, Some(&rig), Default::default());
        let corner_error_px = corner_error(&probe, &target, &poses, &set.names, &pairs);
        Solved {
            cal,
            rms_px: st.rms_px,
            centre_std: [st.intrinsic_std_devs[0][2], st.intrinsic_std_devs[0][3]],
            corner_error_px,
            _dir: dir,
        }
    })
}

#[test]
fn intrinsics_and_stereo_pose_match_the_truth() {
    let s = solved();
    let truth = true_calibration(&rig());
    for (name, a, b) in [
        ("left", &s.cal.left, &truth.left),
        ("right", &s.cal.right, &truth.right),
    ] {
        let (k, t) = (a.intrinsics, b.intrinsics);
        eprintln!("{name}: solved {k:?}\n       truth {t:?}");
        assert!(
            (k.fx / t.fx - 1.0).abs() < 5e-4,
            "{name} fx {} vs {}",
            k.fx,
            t.fx
        );
        assert!(
            (k.fy / t.fy - 1.0).abs() < 5e-4,
            "{name} fy {} vs {}",
            k.fy,
            t.fy
        );
        let [sx, sy] = s.centre_std;
        eprintln!(
            "{name}: focal error {:+.4} % {:+.4} %, centre error ({:+.3}, {:+.3}) px, 1-sigma ({sx:.3}, {sy:.3}) px",
            (k.fx / t.fx - 1.0) * 100.0,
            (k.fy / t.fy - 1.0) * 100.0,
            k.cx - t.cx,
            k.cy - t.cy
        );
        assert!((k.cx - t.cx).abs() < 0.3, "{name} cx {} vs {}", k.cx, t.cx);
        assert!((k.cy - t.cy).abs() < 0.3, "{name} cy {} vs {}", k.cy, t.cy);
        // Distortion: the solved distortion reproduces the true one, in pixels, over the half.
        let mut worst: f64 = 0.0;
        for v in (0..1080).step_by(60) {
            for u in (a.columns[0]..a.columns[1]).step_by(40) {
                let (x, y) = t.undistort_pixel(f64::from(u), f64::from(v));
                let (xs, ys) = k.distort_normalized(x, y);
                let (xt, yt) = t.distort_normalized(x, y);
                worst = worst.max(((xs - xt) * k.fx).hypot((ys - yt) * k.fy));
            }
        }
        eprintln!("{name}: worst mapping error {worst:.4} px");
        assert!(worst < 0.05, "{name} mapping error {worst} px");
    }
    let (b, bt) = (s.cal.baseline_mm(), truth.baseline_mm());
    let dr = s.cal.right_from_left.r().transpose() * truth.right_from_left.r();
    let ang = nalgebra::Rotation3::from_matrix_unchecked(dr)
        .angle()
        .to_degrees();
    eprintln!(
        "baseline {b:.4} vs {bt:.4} mm, rotation error {ang:.5} deg, rms {:.4} px",
        s.rms_px
    );
    assert!((b - bt).abs() < 0.02, "baseline {b} vs {bt}");
    assert!(ang < 0.01, "rotation error {ang} deg");
}

#[test]
fn residuals_are_consistent_with_the_corner_errors() {
    let s = solved();
    let (rms, max) = s.corner_error_px;
    eprintln!(
        "detected vs true corners: rms {rms:.4} px, max {max:.4} px; solver rms {:.4} px",
        s.rms_px
    );
    // Renderer + detector: the corners are found where the true corners project (1 DN noise,
    // 4x4 rotated-grid supersampling, blur 0.7 px).
    assert!(rms < 0.03, "corner error rms {rms} px");
    assert!(max < 0.25, "corner error max {max} px");
    // The model explains everything but the corner errors: the solver's RMS is the corner
    // error less what the free parameters absorb.
    assert!(
        s.rms_px <= rms * 1.05 && s.rms_px >= 0.6 * rms,
        "solver rms {} px vs corner error rms {rms} px",
        s.rms_px
    );
}

#[test]
fn dot_check_with_the_solved_calibration_meets_the_paper() {
    // The check: the calibration solved from the rendered checkerboards above, then the
    // dot target (paper Fig. 15): at least 400 distances, mean <= 2.5 um, max <= 5 um.
    let rig = rig();
    let dir = tempfile::tempdir().expect("tempdir");
    let cap = calib_common::render_dots(&rig, 8, 21, 500, dir.path());
    calib_common::check_dots(&cap, &solved().cal, "solved calibration");
}
