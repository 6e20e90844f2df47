//! Shared by the calibration tests: running the binary, and rendering dot-target views of the
//! reference rig.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use threadgauge::base::rig::Rig;
use threadgauge::calib::target::{DotGrid, Target};
use threadgauge::optics::Probe;
use threadgauge::sim::target::{poses_with_tilt, render_target_capture, TargetRenderOptions};

/// The crate's root.
pub const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// Runs `threadgauge ARGS` in the crate's root, echoing the command and its output.
pub fn run(args: &[&str]) -> Output {
    let out = Command::new(env!("CARGO_BIN_EXE_threadgauge"))
        .args(args)
        .current_dir(ROOT)
        .output()
        .expect("run threadgauge");
    eprintln!(
        "$ threadgauge {}\n{}{}",
        args.join(" "),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// The twin's dot grid (calib/targets/twin-dots-7x9-2mm.toml).
pub fn dot_grid() -> DotGrid {
    DotGrid {
        cols: 7,
        rows: 9,
        pitch_mm: 2.0,
        dot_diameter_mm: 0.8,
        accuracy_um: Some(1.5),
    }
}

/// Renders `views` dot-grid views of `rig` (tilted 10-25 deg, poses from `pose_seed`, noise
/// from `noise_seed`) as a capture `dir/dots`; returns its path.
pub fn render_dots(
    rig: &Rig,
    views: usize,
    pose_seed: u64,
    noise_seed: u64,
    dir: &Path,
) -> PathBuf {
    let target = Target::Dots(dot_grid());
    let poses = poses_with_tilt(&Probe::new(rig), &target, views, pose_seed, [10.0, 25.0]);
    let cap = dir.join("dots");
    render_target_capture(
        rig,
        &target,
        &poses,
        &TargetRenderOptions::default(),
        noise_seed,
        &cap,
    )
    .expect("render dots");
    cap
}

/// Reconstructs the dots of `cap` with `cal`, prints the report under `label` and checks the
/// paper's figures (Fig. 15): at least 400 distances, mean <= 2.5 um, max <= 5 um.
pub fn check_dots(
    cap: &Path,
    cal: &threadgauge::base::Calibration,
    label: &str,
) -> threadgauge::calib::verify::VerifyReport {
    let set = threadgauge::calib::workflow::load_image_set(cap).expect("load dots");
    let rep = threadgauge::calib::verify::verify_dots(&set, &dot_grid(), cal).expect("verify");
    eprintln!(
        "{label}: {} distances from {} images (rejected {:?}): max {:.2} um, mean {:.2} um, rms {:.2} um",
        rep.errors_um.len(),
        rep.images_used.len(),
        rep.rejected,
        rep.max_error_um,
        rep.mean_error_um,
        rep.rms_error_um
    );
    assert!(
        rep.errors_um.len() >= 400,
        "only {} distances",
        rep.errors_um.len()
    );
    assert!(rep.mean_error_um <= 2.5, "mean {} um", rep.mean_error_um);
    assert!(rep.max_error_um <= 5.0, "max {} um", rep.max_error_um);
    rep
}
