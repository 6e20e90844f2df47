//! The twin's setting ring: `simulate --ring` writes a capture whose truth lies on the ring's
//! cylinder, whose manifest records the ring, and whose calib.json carries the as-built faces
//! (rig face errors) that differ from the design by the errors given; `calib faces` solves it
//! and refuses to overwrite without --force. One frame, rendered once by the binary.

use nalgebra::{Point3, Vector3};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use threadgauge::base::Calibration;
use threadgauge::calib::faces::SettingRingSpec;
use threadgauge::capture::{Capture, Truth};
use threadgauge::sim::RingTruth;

const BIN: &str = env!("CARGO_BIN_EXE_threadgauge");
const RIG: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/hw/rigs/reference-as-built.toml"
);

struct Rendered {
    _dir: tempfile::TempDir,
    capture: PathBuf,
}

fn rendered() -> &'static Rendered {
    static R: OnceLock<Rendered> = OnceLock::new();
    R.get_or_init(|| {
        assert!(Path::new(RIG).exists(), "as-built rig missing: {RIG}");
        let dir = tempfile::tempdir().expect("tempdir");
        let capture = dir.path().join("ring");
        let out = Command::new(BIN)
            .args(["simulate", "--rig", RIG, "--ring", "70.0", "--frames", "1"])
            .args([
                "--offset-mm",
                "0.3",
                "--tilt-deg",
                "0.2",
                "--seed",
                "3",
                "--out",
            ])
            .arg(&capture)
            .output()
            .expect("run simulate");
        assert!(
            out.status.success(),
            "simulate --ring failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        Rendered { _dir: dir, capture }
    })
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> T {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn ring_capture_truth_lies_on_the_cylinder_and_the_manifest_records_the_ring() {
    let r = rendered();
    let cap = Capture::open(&r.capture).expect("capture");
    let ring = cap
        .manifest
        .target
        .as_deref()
        .and_then(SettingRingSpec::from_target_toml)
        .expect("manifest target records the setting ring");
    assert_eq!(ring.diameter_mm, 70.0);
    assert!(cap.manifest.thread.is_none());
    let truth: Truth = cap
        .read_truth()
        .expect("truth parses")
        .expect("truth.jsonl");
    let rt: RingTruth = read_json(&r.capture.join("ring.json"));
    assert_eq!(truth.thread, "setting-ring");
    let axis = &rt.frames[0];
    let (p0, dir) = (
        Point3::from(axis.axis_point_mm),
        Vector3::from(axis.axis_direction),
    );
    // The probe is tilted 0.2 deg in the ring.
    let tilt = dir.angle(&Vector3::z()).to_degrees();
    assert!((tilt - 0.2).abs() < 1e-9, "ring axis tilt {tilt} deg");
    let mut n = 0;
    for s in &truth.frames[0].sections {
        assert!(
            s.points_mm.len() > 100,
            "face {}: {} points",
            s.face,
            s.points_mm.len()
        );
        for p in &s.points_mm {
            let w = Point3::from(*p) - p0;
            let rho = (w - dir * w.dot(&dir)).norm();
            assert!((rho - 35.0).abs() < 1e-6, "face {}: radius {rho}", s.face);
            n += 1;
        }
    }
    assert_eq!(truth.frames[0].sections.len(), 4);
    // The laser lines are in the image where the truth says.
    let img = cap
        .read_frame(&cap.manifest.frames[0])
        .expect("frame")
        .to_f32();
    let w = cap.manifest.camera.width_px as usize;
    let mut bright = 0;
    let mut total = 0;
    for c in &truth.frames[0].centrelines {
        for px in c.points_px.iter().step_by(20) {
            let (u, v) = (px[0].round() as usize, px[1].round() as usize);
            total += 1;
            if img[v * w + u] > 60.0 {
                bright += 1;
            }
        }
    }
    eprintln!("{n} truth points on the cylinder; {bright}/{total} centreline samples bright");
    assert!(total > 100 && bright * 10 >= total * 9, "{bright}/{total}");
}

#[test]
fn as_built_faces_differ_from_the_design_by_the_rig_errors() {
    let r = rendered();
    let truth = Calibration::load(&r.capture.join("calib.json")).expect("calib.json");
    let rig = threadgauge::optics::load_rig(Path::new(RIG)).expect("rig");
    let design = threadgauge::optics::true_calibration(&rig.nominal());
    let errs = rig.prism.face_errors.expect("rig has face errors");
    let g = rig.prism.gamma_deg.to_radians();
    for (k, e) in errs.iter().enumerate() {
        let a = Vector3::from(truth.prism_faces[k].normal)
            .angle(&Vector3::from(design.prism_faces[k].normal))
            .to_degrees();
        let expect = (e.gamma_error_deg.powi(2) + (g.sin() * e.azimuth_error_deg).powi(2)).sqrt();
        assert!(
            (a - expect).abs() < 2e-3,
            "face {k}: {a} deg vs {expect} deg"
        );
    }
    // The stereo pair does not depend on the prism.
    assert_eq!(truth.right_from_left, design.right_from_left);
}

#[test]
fn calib_faces_solves_the_capture_and_refuses_to_overwrite() {
    let r = rendered();
    let dir = tempfile::tempdir().expect("tempdir");
    let rig = threadgauge::optics::load_rig(Path::new(RIG)).expect("rig");
    let start = dir.path().join("design.json");
    threadgauge::optics::true_calibration(&rig.nominal())
        .save(&start, false)
        .expect("design calibration");
    let out = dir.path().join("solved.json");
    let run = |force: bool| {
        let mut c = Command::new(BIN);
        c.args(["calib", "faces", "--capture"])
            .arg(&r.capture)
            .arg("--calib")
            .arg(&start)
            .arg("--out")
            .arg(&out)
            .arg("--json");
        if force {
            c.arg("--force");
        }
        c.output().expect("run calib faces")
    };
    let first = run(false);
    assert!(
        first.status.success(),
        "calib faces failed: {}",
        String::from_utf8_lossy(&first.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&first.stdout).expect("json output");
    assert_eq!(v["diameter_mm"], 70.0);
    assert_eq!(v["frames"], 1);
    let rms = v["residual_rms_mm"].as_f64().expect("rms");
    let before = v["start_residual_rms_mm"].as_f64().expect("start rms");
    assert!(rms < 0.5 * before, "rms {rms} vs design {before}");
    let cal = Calibration::load(&out).expect("solved calibration");
    assert!(
        cal.provenance
            .notes
            .iter()
            .any(|n| n.starts_with("prism faces from setting ring D=70.000 mm, 1 frames")),
        "{:?}",
        cal.provenance.notes
    );
    let again = run(false);
    assert!(!again.status.success());
    let msg = String::from_utf8_lossy(&again.stderr);
    assert!(msg.contains("--force"), "{msg}");
    assert!(run(true).status.success());
}
