//! A calibration solved as an instrument's would be: the stereo pair from rendered checkerboard
//! views, the prism faces from rendered setting-ring frames (not the twin's true one).

use threadgauge::app::ring::{observe_frame, ring_pipeline};
use threadgauge::base::rig::Rig;
use threadgauge::base::Calibration;
use threadgauge::calib::camera::SolveOptions;
use threadgauge::calib::faces::{apply_solution, solve_faces, FaceSolveOptions};
use threadgauge::calib::target::{Checkerboard, Target};
use threadgauge::calib::workflow;
use threadgauge::optics::Probe;
use threadgauge::sim::target::{calibration_poses, render_target_capture, TargetRenderOptions};
use threadgauge::sim::{SettingRing, SimOptions, Simulator};
use threadgauge::thread::spec::{InternalThread, PipeSize, ThreadErrors, ThreadForm};

/// Diameter of the rendered setting ring, mm.
pub const RING_DIAMETER_MM: f64 = 70.0;

/// The reference rig with its lens stopped to `f_number`.
pub fn rig(f_number: f64) -> Rig {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");
    let mut rig = threadgauge::optics::load_rig(std::path::Path::new(path)).expect("rig");
    rig.camera.f_number = f_number;
    rig
}

/// Stereo pair from 20 rendered checkerboard views, faces from 3 rendered ring frames; the
/// calibration and a line on how it came out.
pub fn solved_calibration(rig: &Rig) -> (Calibration, String) {
    let probe = Probe::new(rig);
    let target = Target::Checkerboard(Checkerboard {
        cols: 9,
        rows: 13,
        square_mm: 1.8,
        accuracy_um: Some(1.0),
    });
    let poses = calibration_poses(&probe, &target, 20, 7);
    let dir = tempfile::tempdir().expect("tempdir");
    let cap = dir.path().join("cb");
    render_target_capture(
        rig,
        &target,
        &poses,
        &TargetRenderOptions::default(),
        100,
        &cap,
    )
    .expect("render checkerboards");
    let set = workflow::load_image_set(&cap).expect("load");
    let t = set.target.clone().expect("target");
    let cols = workflow::split_columns(rig);
    let (st, _pairs, _rej) = workflow::solve_stereo(
        (&set, Some(cols.0)),
        (&set, Some(cols.1)),
        &t,
        &SolveOptions::brown_conrady()
            .fix(&["p1", "p2", "k3"])
            .expect("model")
            .shared(true),
    )
    .expect("stereo solve");
    let start = workflow::build_calibration(&st, set.size, cols, Some(rig), Default::default());
    // The ring: the probe offset and tilted in it, turned between frames.
    let mut ring_rig = rig.clone();
    ring_rig.placement.radial_offset_mm = 0.4;
    ring_rig.placement.tilt_deg = 0.3;
    let thread = InternalThread::new(
        ThreadForm::Api10Rd,
        PipeSize::Tubing2_7_8,
        ThreadErrors::default(),
    )
    .expect("thread");
    let ring = Simulator::new(
        &ring_rig,
        thread,
        SimOptions {
            seed: 5,
            rotate_deg_per_frame: 120.0,
            ..SimOptions::default()
        },
    )
    .expect("sim")
    .with_ring(SettingRing {
        diameter_mm: RING_DIAMETER_MM,
        length_mm: 80.0,
    })
    .expect("ring");
    let mut pipe = ring_pipeline(&start, rig, RING_DIAMETER_MM).expect("ring pipeline");
    let obs: Vec<_> = (0..3)
        .map(|seq| {
            let (img, _) = ring.render_frame(seq, true);
            observe_frame(&mut pipe, &img, seq).expect("ring frame")
        })
        .collect();
    let sol = solve_faces(&start, &obs, RING_DIAMETER_MM, &FaceSolveOptions::default())
        .expect("face solve");
    let cal = apply_solution(&start, &sol, "bench accuracy_e2e");
    let d = cal.left.intrinsics.dist;
    (
        cal,
        format!(
            "stereo rms {:.3} px, k1 {:+.4} k2 {:+.4} (rig {:+.4} {:+.4})",
            st.rms_px, d[0], d[1], rig.camera.distortion[0], rig.camera.distortion[1]
        ),
    )
}
