//! `calib capture` end to end: the twin (`--camera sim`, laser emulator kept off) and a
//! replayed rendered capture, each followed by `calib solve` on the result; and a real
//! libaravis camera (the in-process Fake, which shows no checkerboard) ending cleanly.

mod calib_common;

use std::path::Path;
use threadgauge::base::LaserState;
use threadgauge::capture::Capture;

use calib_common::{run, ROOT};

fn target() -> String {
    format!("{ROOT}/calib/targets/twin-checker-9x13-1.8mm.toml")
}

/// `calib solve --split-halves` on a capture; returns its JSON report.
fn solve(dir: &Path, out: &Path) -> serde_json::Value {
    let o = run(&[
        "calib",
        "solve",
        "--images",
        dir.to_str().expect("utf-8 path"),
        "--split-halves",
        "--fix",
        "p1,p2,k3",
        "--json",
        "--out",
        out.to_str().expect("utf-8 path"),
    ]);
    assert!(o.status.success(), "calib solve failed");
    serde_json::from_slice(&o.stdout).expect("solve prints JSON")
}

#[test]
fn sim_session_keeps_covering_views_and_solves() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let cap = tmp.path().join("session");
    let o = run(&[
        "calib",
        "capture",
        "--camera",
        "sim",
        "--laser",
        "emulator",
        "--target",
        &target(),
        "--out",
        cap.to_str().expect("utf-8 path"),
        "--views",
        "8",
        "--max-frames",
        "14",
        "--tilt-deg",
        "15,45",
    ]);
    assert!(o.status.success(), "calib capture failed");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("regions"), "coverage summary printed");
    let c = Capture::open(&cap).expect("a complete capture");
    assert!(c.manifest.complete);
    assert!(c.manifest.target.is_some(), "target recorded");
    assert!(c.manifest.rig.is_some(), "rig recorded");
    let n = c.manifest.frames.len();
    assert!((3..=8).contains(&n), "{n} views kept");
    assert!(c.manifest.frames.iter().all(|f| f.laser == LaserState::Off));
    let rep = solve(&cap, &tmp.path().join("cal.json"));
    assert_eq!(rep["images_used"].as_u64(), Some(n as u64));
    let rms = rep["rms_px"].as_f64().expect("rms");
    assert!(rms < 0.1, "rms {rms} px");
    let truth = threadgauge::optics::true_calibration(
        &threadgauge::optics::load_rig(Path::new(&format!("{ROOT}/hw/rigs/reference.toml")))
            .expect("rig"),
    );
    let b = rep["baseline"].as_f64().expect("baseline");
    assert!(
        (b - truth.baseline_mm()).abs() < 0.1,
        "baseline {b} vs {}",
        truth.baseline_mm()
    );
}

#[test]
fn replayed_capture_is_a_camera_too() {
    use threadgauge::calib::target::Target;
    use threadgauge::optics::Probe;
    use threadgauge::sim::target::{poses_with_tilt, render_target_capture, TargetRenderOptions};
    let tmp = tempfile::tempdir().expect("tempdir");
    let rig = threadgauge::optics::load_rig(Path::new(&format!("{ROOT}/hw/rigs/reference.toml")))
        .expect("rig");
    let t = Target::load(Path::new(&target())).expect("target");
    let poses = poses_with_tilt(&Probe::new(&rig), &t, 5, 11, [20.0, 40.0]);
    let src = tmp.path().join("rendered");
    render_target_capture(&rig, &t, &poses, &TargetRenderOptions::default(), 5, &src)
        .expect("render");
    let cap = tmp.path().join("session");
    let o = run(&[
        "calib",
        "capture",
        "--camera",
        &format!("replay:{}", src.display()),
        "--rig",
        "hw/rigs/reference.toml",
        "--target",
        &target(),
        "--out",
        cap.to_str().expect("utf-8 path"),
    ]);
    assert!(o.status.success(), "calib capture failed");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("stream ended"), "{stdout}");
    let c = Capture::open(&cap).expect("a complete capture");
    assert!(
        c.manifest.frames.len() >= 3,
        "{} views",
        c.manifest.frames.len()
    );
    let rep = solve(&cap, &tmp.path().join("cal.json"));
    assert!(rep["rms_px"].as_f64().expect("rms") < 0.1);
}

#[cfg(feature = "genicam")]
#[test]
fn genicam_fake_camera_without_a_board_ends_cleanly() {
    threadgauge::driver::camera::genicam::enable_fake_interface();
    let list = threadgauge::app::cameras::registry()
        .enumerate()
        .expect("enumerate");
    let fake = list
        .iter()
        .find(|d| d.id.starts_with("genicam:") && d.id.contains("Fake") && !d.id.contains("GV"))
        .unwrap_or_else(|| panic!("no Fake-interface camera in {list:?}"));
    let tmp = tempfile::tempdir().expect("tempdir");
    let cap = tmp.path().join("session");
    let o = run(&[
        "calib",
        "capture",
        "--fake",
        "--camera",
        &fake.id,
        "--target",
        &format!("{ROOT}/calib/targets/checker-9x6-25mm.toml"),
        "--out",
        cap.to_str().expect("utf-8 path"),
        "--max-frames",
        "4",
    ]);
    assert!(!o.status.success(), "nothing captured is an error");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("no target found in 4 frames"), "{stderr}");
    assert!(!cap.join("manifest.json").exists(), "nothing written");
}
