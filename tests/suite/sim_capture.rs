//! `threadgauge simulate` end to end: a real capture directory with manifest, frames, truth
//! and calibration; deliberate errors in the truth and in the rendered geometry; bad flags.

use std::path::Path;
use std::process::Command;
use threadgauge::base::Calibration;
use threadgauge::base::LaserState;
use threadgauge::capture::{read_json, Capture, Truth};
use threadgauge::sim::{SimOptions, Simulator};
use threadgauge::thread::spec::{InternalThread, PipeSize, ThreadErrors, ThreadForm};

const RIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");

fn threadgauge(args: &[&str]) -> std::process::Output {
    assert!(Path::new(RIG).exists(), "reference rig {RIG} missing");
    Command::new(env!("CARGO_BIN_EXE_threadgauge"))
        .args(args)
        .output()
        .expect("run threadgauge")
}

#[test]
fn simulate_writes_a_complete_capture_with_truth_and_calibration() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("cap");
    let o = threadgauge(&[
        "simulate",
        "--rig",
        RIG,
        "--thread",
        "api-8rd",
        "--frames",
        "2",
        "--seed",
        "3",
        "--rotate-deg-per-frame",
        "5",
        "--laser",
        "alternate",
        "--offset-mm",
        "0.4",
        "--tilt-deg",
        "-0.2",
        "--lead-error-mm-per-in",
        "0.1",
        "--taper-error-mm-per-m",
        "8",
        "--height-error-mm",
        "-0.15",
        "--out",
        out.to_str().expect("utf-8 path"),
    ]);
    assert!(
        o.status.success(),
        "simulate failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let cap = Capture::open(&out).expect("capture opens");
    let m = &cap.manifest;
    assert!(m.complete);
    assert_eq!(m.source, "simulate");
    assert_eq!(m.thread.as_deref(), Some("api-8rd"));
    assert_eq!(m.frames.len(), 2);
    assert_eq!(m.frames[0].laser, LaserState::On);
    assert_eq!(m.frames[1].laser, LaserState::Off);
    assert_eq!(m.frames[1].probe_rotation_deg, Some(5.0));
    let rig = m.rig.as_ref().expect("rig in manifest");
    assert_eq!(rig.placement.radial_offset_mm, 0.4);
    assert_eq!(rig.placement.tilt_deg, -0.2);
    for rec in &m.frames {
        let img = cap
            .read_frame(rec)
            .expect("frame decodes with the manifest's size");
        assert_eq!((img.width(), img.height()), (1440, 1080));
    }
    // Deliberate errors are in the truth: pitch 3.175 * (1 + 0.1 / 25.4), taper 70.5 mm/m,
    // height 1.810 - 0.15 mm.
    let truth: Truth = cap
        .read_truth()
        .expect("truth parses")
        .expect("truth.jsonl");
    assert!(
        (truth.pitch_mm - 3.175 * (1.0 + 0.1 / 25.4)).abs() < 1e-9,
        "{}",
        truth.pitch_mm
    );
    assert!((truth.taper_mm_per_m - 70.5).abs() < 1e-9);
    assert!((truth.thread_height_mm - (1.80975 - 0.15)).abs() < 1e-9);
    assert_eq!(truth.frames.len(), 2);
    assert_eq!(truth.frames[0].sections.len(), 4);
    assert_eq!(
        truth.frames[0]
            .centrelines
            .iter()
            .map(|c| (c.face, c.view))
            .collect::<std::collections::HashSet<_>>()
            .len(),
        8
    );
    assert!(
        truth.frames[1].centrelines.is_empty(),
        "laser-off frame has no lines"
    );
    // The calibration is the rig's exact one: offset and tilt are placement, not calibration.
    let cal: Calibration = read_json(&cap.calib_path().expect("calib.json")).expect("calib parses");
    let exact = threadgauge::optics::true_calibration(
        &threadgauge::optics::load_rig(Path::new(RIG)).expect("rig"),
    );
    for (a, b) in cal.prism_faces.iter().zip(&exact.prism_faces) {
        let dn: f64 = (0..3).map(|i| (a.normal[i] - b.normal[i]).abs()).sum();
        assert!(dn < 1e-12 && (a.d - b.d).abs() < 1e-9, "{a:?} vs {b:?}");
    }
    for i in 0..3 {
        assert!(
            (cal.right_from_left.translation[i] - exact.right_from_left.translation[i]).abs()
                < 1e-9
        );
    }
    // Writing into the same directory again is refused.
    let again = threadgauge(&[
        "simulate",
        "--rig",
        RIG,
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("refusing to overwrite"));
}

#[test]
fn bad_flags_give_clear_errors() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("x");
    let out = out.to_str().expect("utf-8");
    let cases: &[(&[&str], &str)] = &[
        (&["--thread", "m12"], "unknown thread form `m12`"),
        (&["--offset-mm", "9"], "--offset-mm 9"),
        (&["--tilt-deg", "-7"], "--tilt-deg -7"),
        (&["--noise", "-1"], "--noise -1"),
        (&["--frames", "0"], "--frames 0"),
        (&["--height-error-mm", "0.6"], "height error"),
        (&["--laser", "blink"], "invalid value 'blink'"),
        (&["--target", "grid"], "invalid value 'grid'"),
    ];
    for (extra, expect) in cases {
        let mut args = vec!["simulate", "--rig", RIG, "--out", out];
        args.extend_from_slice(extra);
        let o = threadgauge(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{extra:?} should fail");
        assert!(
            err.contains(expect),
            "{extra:?}: expected `{expect}` in: {err}"
        );
    }
    let o = threadgauge(&["simulate", "--rig", "/nonexistent/rig.toml", "--out", out]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent/rig.toml"));
    assert!(
        !Path::new(out).join("manifest.json").exists(),
        "nothing written on bad flags"
    );
}

/// Pitch, height and taper measured directly on the true 3D profiles (coaxial probe, so the
/// radius about the probe axis is the radius about the pipe axis).
fn profile_parameters(errors: ThreadErrors) -> (f64, f64, f64, InternalThread) {
    let rig = threadgauge::optics::load_rig(Path::new(RIG)).expect("rig");
    let thread =
        InternalThread::new(ThreadForm::Api10Rd, PipeSize::Tubing2_7_8, errors).expect("thread");
    let sim = Simulator::new(&rig, thread.clone(), SimOptions::noise_free(0)).expect("sim");
    let sections = sim.lit_sections(&sim.pose(0));
    let (mut pitches, mut heights, mut tapers) = (Vec::new(), Vec::new(), Vec::new());
    for s in &sections {
        let pts: Vec<(f64, f64)> = s
            .points_probe
            .iter()
            .map(|p| (p.z, (p.x * p.x + p.y * p.y).sqrt()))
            .collect();
        // Crest and root envelopes: the extreme radius in each pitch window, regressed on z.
        let z0 = pts[0].0;
        let p = thread.pitch_mm();
        let turns = ((pts[pts.len() - 1].0 - z0) / p).floor() as usize;
        let used: Vec<(f64, f64)> = pts
            .iter()
            .copied()
            .filter(|q| q.0 < z0 + turns as f64 * p)
            .collect();
        let mut crests = Vec::new();
        let mut roots = Vec::new();
        for k in 0..turns {
            let win = used
                .iter()
                .filter(|q| q.0 >= z0 + k as f64 * p && q.0 < z0 + (k + 1) as f64 * p);
            let lo = win
                .clone()
                .fold((0.0, f64::MAX), |m, q| if q.1 < m.1 { *q } else { m });
            let hi = win.fold((0.0, f64::MIN), |m, q| if q.1 > m.1 { *q } else { m });
            crests.push(lo);
            roots.push(hi);
        }
        let fit = |v: &[(f64, f64)]| {
            let n = v.len() as f64;
            let (mz, mr) = (
                v.iter().map(|q| q.0).sum::<f64>() / n,
                v.iter().map(|q| q.1).sum::<f64>() / n,
            );
            let b = v.iter().map(|q| (q.0 - mz) * (q.1 - mr)).sum::<f64>()
                / v.iter().map(|q| (q.0 - mz).powi(2)).sum::<f64>();
            (mr - b * mz, b)
        };
        let (ac, bc) = fit(&crests[1..crests.len() - 1]);
        let (_, br) = fit(&roots[1..roots.len() - 1]);
        tapers.push(-(bc + br) * 1e3);
        heights.push(
            roots[1..roots.len() - 1]
                .iter()
                .map(|q| q.1 - (ac + bc * q.0))
                .sum::<f64>()
                / (roots.len() - 2) as f64,
        );
        let slope = bc;
        let mz = 0.0;
        let det: Vec<f64> = used.iter().map(|q| q.1 - slope * (q.0 - mz)).collect();
        // Pitch: mean spacing of upward crossings of the mid level.
        let mid = 0.5
            * (det.iter().cloned().fold(f64::MIN, f64::max)
                + det.iter().cloned().fold(f64::MAX, f64::min));
        let mut cross = Vec::new();
        for i in 1..det.len() {
            if det[i - 1] < mid && det[i] >= mid {
                let f = (mid - det[i - 1]) / (det[i] - det[i - 1]);
                cross.push(used[i - 1].0 + f * (used[i].0 - used[i - 1].0));
            }
        }
        pitches.push((cross[cross.len() - 1] - cross[0]) / (cross.len() - 1) as f64);
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    (mean(&pitches), mean(&heights), mean(&tapers), thread)
}

#[test]
fn deliberate_errors_are_rendered_into_the_true_profiles() {
    let (p0, h0, t0, nominal) = profile_parameters(ThreadErrors::default());
    let (p1, h1, t1, bad) = profile_parameters(ThreadErrors {
        lead_error_mm_per_in: 0.10,
        taper_error_mm_per_m: 8.0,
        height_error_mm: -0.15,
        dent: None,
    });
    eprintln!(
        "nominal: pitch {p0:.5} height {h0:.5} taper {t0:.3}; with errors: {p1:.5} {h1:.5} {t1:.3}"
    );
    // The profiles carry the thread as rendered, to the precision of this crude estimate.
    assert!((p0 - nominal.pitch_mm()).abs() < 2e-3, "pitch {p0}");
    assert!((p1 - bad.pitch_mm()).abs() < 2e-3, "pitch {p1}");
    assert!(
        (h0 - nominal.thread_height_mm()).abs() < 0.02,
        "height {h0}"
    );
    assert!((h1 - bad.thread_height_mm()).abs() < 0.02, "height {h1}");
    assert!((t0 - 62.5).abs() < 1.5, "taper {t0}");
    assert!((t1 - 70.5).abs() < 1.5, "taper {t1}");
    assert!((h0 - h1 - 0.15).abs() < 0.01 && (t1 - t0 - 8.0).abs() < 0.5);
}

#[test]
fn simulate_target_renders_a_calibration_capture() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("dots");
    let o = threadgauge(&[
        "simulate",
        "--rig",
        RIG,
        "--target",
        "dots",
        "--frames",
        "1",
        "--seed",
        "2",
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert!(
        o.status.success(),
        "simulate --target failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let cap = Capture::open(&out).expect("capture");
    assert_eq!(cap.manifest.frames.len(), 1);
    assert!(cap
        .manifest
        .target
        .as_deref()
        .is_some_and(|t| t.contains("dots")));
    assert!(cap.calib_path().is_some());
}
