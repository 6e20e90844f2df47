//! The app layer's workflows called in-process: measure a rendered frame, replay a small
//! rendered capture (laser on, off, on), the demo, the design report and sweep, the setting-ring
//! faces; and the binary's `--json` output of measure and replay parsed back into the app's own
//! types (the types are the contract). One thread capture and one ring capture, rendered once.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use threadgauge::app::demo::{self, DemoOptions};
use threadgauge::app::design::{self, DesignOptions, SweepOptions};
use threadgauge::app::faces::{self, FacesOptions};
use threadgauge::app::measure::{self, MeasureOptions, MeasureReport, Setup};
use threadgauge::app::output::OUTPUT_FORMAT_VERSION;
use threadgauge::app::replay::{self, ReplayFrame, ReplayOptions, SummaryLine};
use threadgauge::app::simulate::{self, CaptureKind, LaserMode, SimulateOptions};
use threadgauge::capture::{Capture, Truth};

const BIN: &str = env!("CARGO_BIN_EXE_threadgauge");
const RIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");

struct Rendered {
    _dir: tempfile::TempDir,
    root: PathBuf,
    capture: PathBuf,
    truth: Truth,
    progress: Vec<(u64, u64)>,
}

/// Three frames of an API 10-round box, laser on, off, on, rendered through `app::simulate`.
fn rendered() -> &'static Rendered {
    static R: OnceLock<Rendered> = OnceLock::new();
    R.get_or_init(|| {
        let dir = tempfile::tempdir().expect("tempdir");
        let root = dir.path().to_path_buf();
        let capture = root.join("cap");
        let opts = SimulateOptions {
            frames: 3,
            seed: 5,
            laser: LaserMode::Alternate,
            rotate_deg_per_frame: 4.0,
            ..SimulateOptions::new(RIG.into(), capture.clone())
        };
        let mut progress = Vec::new();
        let r = simulate::simulate(&opts, |done, n| progress.push((done, n))).expect("simulate");
        assert_eq!(r.format_version, OUTPUT_FORMAT_VERSION);
        assert_eq!(r.kind, CaptureKind::Thread);
        assert_eq!(r.frames, 3);
        let truth: Truth = Capture::open(&capture)
            .and_then(|c| c.read_truth())
            .expect("truth.jsonl parses")
            .expect("truth.jsonl");
        Rendered {
            _dir: dir,
            root,
            capture,
            truth,
            progress,
        }
    })
}

fn setup(cap: &Path) -> Setup {
    Setup {
        rig: RIG.into(),
        calib: cap.join("calib.json"),
        thread: "api-10rd".into(),
    }
}

#[test]
fn simulate_reports_progress_per_frame() {
    let r = rendered();
    assert_eq!(r.progress, vec![(1, 3), (2, 3), (3, 3)]);
}

#[test]
fn measure_a_rendered_frame_against_its_truth() {
    let r = rendered();
    let ply = r.root.join("frame0.ply");
    let opts = MeasureOptions {
        frame: r.capture.join("frames/000000.png"),
        setup: setup(&r.capture),
        ply: Some(ply.clone()),
        force: false,
    };
    let m = measure::measure(&opts).expect("measure");
    assert_eq!(m.format_version, OUTPUT_FORMAT_VERSION);
    assert_eq!(m.verdict, "pass", "{m:?}");
    let e = m.elements().expect("measured");
    assert!(
        (e.pitch_mm - r.truth.pitch_mm).abs() < 0.01,
        "{e:?} vs {}",
        r.truth.pitch_mm
    );
    assert!(
        (e.thread_height_mm - r.truth.thread_height_mm).abs() < 0.015,
        "{e:?} vs {}",
        r.truth.thread_height_mm
    );
    assert!(m.teeth >= 2 && !m.sections.is_empty(), "{m:?}");
    assert!(m.timing_us.total > 0.0 && m.timing_us.decode > 0.0);
    assert!(std::fs::read_to_string(&ply)
        .expect("ply")
        .starts_with("ply\n"));
    // The PLY is not replaced without `force`.
    let again = measure::measure(&opts).expect_err("ply exists");
    assert!(again.to_string().contains("--force"), "{again}");
}

#[test]
fn replay_a_rendered_capture_with_a_background_frame() {
    let r = rendered();
    let opts = ReplayOptions {
        dir: r.capture.clone(),
        truth: true,
        ..ReplayOptions::default()
    };
    let mut seen = Vec::new();
    let rep = replay::replay(&opts, |done, n, f| seen.push((done, n, f.frame()))).expect("replay");
    assert_eq!(seen, vec![(1, 3, 0), (2, 3, 1), (3, 3, 2)]);
    assert_eq!(rep.frames.len(), 3);
    assert_eq!(rep.thread, "api-10rd");
    match &rep.frames[1] {
        ReplayFrame::Background(b) => assert!(b.background && b.laser == "off", "{b:?}"),
        other => panic!("frame 1 should be the background: {other:?}"),
    }
    for f in [&rep.frames[0], &rep.frames[2]] {
        let ReplayFrame::Measured(m) = f else {
            panic!("a laser-on frame not measured: {f:?}");
        };
        assert_eq!(m.verdict, "pass");
        let err = m.error.expect("error vs truth");
        assert!(
            err.pitch_mm.abs() < 0.01 && err.thread_height_mm.abs() < 0.015,
            "{err:?}"
        );
    }
    let ReplayFrame::Measured(last) = &rep.frames[2] else {
        unreachable!()
    };
    assert_eq!(last.background_frame, Some(1));
    let s = &rep.summary;
    assert_eq!(
        (s.frames, s.frames_measured, s.background_frames),
        (2, 2, 1)
    );
    assert_eq!(s.verdict, "pass");
    let c = s.combined.as_ref().expect("combined");
    assert_eq!(c.frames_used, 2);
    let truth = s.truth.expect("truth");
    assert_eq!(truth.pitch_mm, r.truth.pitch_mm);
    let err = s.error.expect("summary error");
    assert!((c.pitch_mm - r.truth.pitch_mm - err.pitch_mm).abs() < 1e-12);
    assert!(err.pitch_mm.abs() < 0.01, "{err:?}");
    assert!(c.uncertainty.pitch_mm > 0.0 && c.median_total_us.is_some_and(|t| t > 0.0));

    // The report survives its own JSON.
    let text = serde_json::to_string(&rep).expect("json");
    let back: replay::ReplayReport = serde_json::from_str(&text).expect("parse back");
    assert_eq!(back.frames.len(), 3);
    assert_eq!(back.summary, rep.summary);
    assert!(matches!(back.frames[1], ReplayFrame::Background(_)));
}

#[test]
fn binary_json_parses_into_the_app_types() {
    let r = rendered();
    let out = Command::new(BIN)
        .arg("replay")
        .arg(&r.capture)
        .args(["--json", "--truth"])
        .output()
        .expect("replay");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 4, "{text}");
    let frames: Vec<ReplayFrame> = lines[..3]
        .iter()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect();
    assert!(matches!(frames[0], ReplayFrame::Measured(_)));
    assert!(matches!(frames[1], ReplayFrame::Background(_)));
    assert!(matches!(frames[2], ReplayFrame::Measured(_)));
    let summary: SummaryLine = serde_json::from_str(lines[3]).expect("summary line");
    assert_eq!(summary.format_version, OUTPUT_FORMAT_VERSION);
    // The binary's numbers are the in-process workflow's (timings aside).
    let opts = ReplayOptions {
        dir: r.capture.clone(),
        truth: true,
        ..ReplayOptions::default()
    };
    let rep = replay::replay(&opts, |_, _, _| {}).expect("replay");
    let (a, b) = (
        summary.summary.combined.as_ref().expect("combined"),
        rep.summary.combined.as_ref().expect("combined"),
    );
    assert_eq!(a.pitch_mm, b.pitch_mm);
    assert_eq!(a.thread_height_mm, b.thread_height_mm);
    assert_eq!(summary.summary.error, rep.summary.error);

    let out = Command::new(BIN)
        .arg("measure")
        .arg(r.capture.join("frames/000002.png"))
        .args(["--rig", RIG, "--calib"])
        .arg(r.capture.join("calib.json"))
        .arg("--json")
        .output()
        .expect("measure");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let m: MeasureReport = serde_json::from_slice(&out.stdout).expect("MeasureReport");
    assert_eq!(m.format_version, OUTPUT_FORMAT_VERSION);
    assert_eq!(m.verdict, "pass");
    assert!(m.margins.is_some_and(|v| v.pass));
    assert!((m.pitch_mm.expect("pitch") - r.truth.pitch_mm).abs() < 0.01);
}

#[test]
fn demo_renders_and_measures_within_tolerance() {
    let dir = tempfile::tempdir().expect("tempdir");
    let r = demo::run(&DemoOptions {
        out: Some(dir.path().join("demo")),
        seed: 1,
        force: false,
    })
    .expect("demo");
    assert_eq!(r.format_version, OUTPUT_FORMAT_VERSION);
    for f in [&r.rig_file, &r.frame_file] {
        assert!(Path::new(f).is_file(), "{f}");
    }
    assert!(Path::new(&r.capture).join("truth.jsonl").is_file());
    let e = r.error.expect("measured");
    assert!(
        e.pitch_mm.abs() < 0.01 && e.thread_height_mm.abs() < 0.015,
        "{e:?}"
    );
    assert_eq!(r.measured.verdict, "pass");
    assert!(r.render_s > 0.0);
}

#[test]
fn design_report_and_sweep_of_the_reference_rig() {
    let opts = DesignOptions {
        rig: Some(RIG.into()),
        thread_radius_mm: 35.0,
        delta_deg: None,
        set: vec![("beta".into(), 52.0)],
    };
    let r = design::report(&opts).expect("design");
    assert_eq!(r.format_version, OUTPUT_FORMAT_VERSION);
    assert_eq!(r.inputs.beta_deg, 52.0);
    assert_eq!(r.face_views.len(), 4);
    let baseline = r
        .quantities
        .iter()
        .find(|q| q.key == "baseline_mm")
        .expect("baseline_mm");
    assert!(!baseline.agrees && baseline.note.contains("DISAGREES"));
    assert!(r.disagreements.contains(&"baseline_mm".to_string()));
    let v: serde_json::Value = serde_json::to_value(&r).expect("json");
    assert_eq!(v["baseline_mm"]["agrees"], false);
    assert_eq!(v["inputs"]["beta_deg"], 52.0);
    // The report reads back as the same value (the store and the station read this type).
    let text = serde_json::to_string(&r).expect("json");
    let back: design::DesignReport = serde_json::from_str(&text).expect("design report back");
    assert_eq!(back, r);
    let bad = DesignOptions {
        set: vec![("zeta".into(), 3.0)],
        ..opts.clone()
    };
    let e = design::report(&bad).expect_err("zeta");
    assert!(
        e.to_string().contains("unknown design parameter `zeta`"),
        "{e}"
    );

    let s = design::sweep(
        &opts,
        &SweepOptions {
            param: "beta".into(),
            from: 50.0,
            to: 54.0,
            steps: 2,
        },
    )
    .expect("sweep");
    assert_eq!(s.rows.len(), 3);
    assert_eq!(s.rows[1].value, 52.0);
    let j = s.keys.iter().position(|k| k == "baseline_mm").expect("key");
    let rate = s.rows[1].rates[j].expect("rate");
    let (lo, hi) = (
        s.rows[0].quantities[j].expect("lo"),
        s.rows[2].quantities[j].expect("hi"),
    );
    // The central-difference rate agrees in sign with the change over the sweep.
    assert!(
        rate.is_finite() && rate.signum() == (hi - lo).signum(),
        "{rate} {lo} {hi}"
    );
}

#[test]
fn faces_from_a_one_frame_ring_capture() {
    let dir = tempfile::tempdir().expect("tempdir");
    let ring_rig = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/hw/rigs/reference-as-built.toml"
    );
    let capture = dir.path().join("ring");
    let sim = simulate::simulate(
        &SimulateOptions {
            ring: Some(70.0),
            seed: 3,
            offset_mm: Some(0.3),
            ..SimulateOptions::new(ring_rig.into(), capture.clone())
        },
        |_, _| {},
    )
    .expect("ring capture");
    assert_eq!(sim.kind, CaptureKind::Ring);
    let out = dir.path().join("faces.json");
    let opts = FacesOptions {
        capture: capture.clone(),
        diameter: None,
        calib: capture.join("calib.json"),
        out: out.clone(),
        rig: None,
        tilt_sigma_deg: 0.5,
        offset_sigma_mm: 0.2,
        force: false,
    };
    let r = faces::solve(&opts).expect("faces");
    assert_eq!(r.format_version, OUTPUT_FORMAT_VERSION);
    assert_eq!(r.diameter_mm, 70.0);
    assert_eq!((r.frames, r.faces.len()), (1, 4));
    assert!(r.points_used > 100, "{}", r.points_used);
    assert!(r.residual_rms_mm <= r.start_residual_rms_mm, "{r:?}");
    assert!(out.is_file());
    let text = serde_json::to_string(&r).expect("json");
    let back: faces::FacesReport = serde_json::from_str(&text).expect("faces report back");
    assert_eq!(back, r);
    let e = faces::solve(&opts).expect_err("exists");
    assert!(e.to_string().contains("--force"), "{e}");
}
