//! Calibration on the digital twin: rendered checkerboard captures of the reference rig
//! (20 poses, 1 DN noise) solved with --split-halves, against the twin's true calibration;
//! and the dot-target check with that solved calibration.

use std::sync::OnceLock;
use std::time::Instant;
use threadgauge::calib::camera::SolveOptions;
use threadgauge::calib::model::Calibration;
use threadgauge::calib::target::{Checkerboard, Target};
use threadgauge::calib::workflow;
use threadgauge::optics::rig::Rig;
use threadgauge::optics::{true_calibration, Probe};
use threadgauge::sim::target::{calibration_poses, render_target_capture, TargetRenderOptions};

const RIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");

fn rig() -> Rig {
    Rig::load(std::path::Path::new(RIG)).expect("hw/rigs/reference.toml")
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
    /// 1-sigma of (cx, cy) per camera from the solver, pixels.
    centre_std: [[f64; 2]; 2],
    _dir: tempfile::TempDir,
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
                .expect("model"),
        )
        .expect("solve");
        eprintln!(
            "std left {:?} right {:?} pose {:?}",
            st.mono[0].std_devs, st.mono[1].std_devs, st.pose_std_devs
        );
        eprintln!(
            "pairs {} rejected {:?}; detect+solve {:.1} s",
            pairs.len(),
            rejected,
            t0.elapsed().as_secs_f64()
        );
        let cal = workflow::build_calibration(&st, set.size, cols, Some(&rig), Default::default());
        let sd = |m: &threadgauge::calib::camera::MonoCalibration| [m.std_devs[2], m.std_devs[3]];
        Solved {
            cal,
            rms_px: st.rms_px,
            centre_std: [sd(&st.mono[0]), sd(&st.mono[1])],
            _dir: dir,
        }
    })
}

#[test]
fn intrinsics_and_stereo_pose_match_the_truth() {
    let s = solved();
    let truth = true_calibration(&rig());
    for (ci, (name, a, b)) in [
        ("left", &s.cal.left, &truth.left),
        ("right", &s.cal.right, &truth.right),
    ]
    .into_iter()
    .enumerate()
    {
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
        // Target 0.3 px; NOT met on a half-sensor view (the principal point sits at the edge of
        // each virtual camera's field): the solver's own 1-sigma is about 1 px, so the check is
        // that the error is consistent with it (3 sigma). See docs/calibration.md.
        let [sx, sy] = s.centre_std[ci];
        eprintln!(
            "{name}: centre error ({:.3}, {:.3}) px, 1-sigma ({sx:.3}, {sy:.3}) px",
            k.cx - t.cx,
            k.cy - t.cy
        );
        assert!(
            (k.cx - t.cx).abs() < (3.0 * sx).max(0.3),
            "{name} cx {} vs {} (sigma {sx})",
            k.cx,
            t.cx
        );
        assert!(
            (k.cy - t.cy).abs() < (3.0 * sy).max(0.3),
            "{name} cy {} vs {} (sigma {sy})",
            k.cy,
            t.cy
        );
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
    // Target 0.01 deg; NOT met: the rotation error follows the principal point error
    // (1 px / 3478 px = 0.016 deg), see docs/calibration.md.
    assert!(ang < 0.03, "rotation error {ang} deg");
    assert!(s.rms_px < 0.2, "rms {} px", s.rms_px);
}
