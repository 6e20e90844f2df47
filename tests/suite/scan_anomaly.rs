//! Anomalies at the ends of a scan's frames (issue 11: "no anomaly on a clean thread"): the
//! station's own scan path (`app::scan_live::scan`, sim stage, sim camera at full resolution,
//! laser emulator) over the station's plan extended by one position so that every element is
//! judged, and a dent on the last full-crest tooth at the end of a scan's length.
//!
//! Before the fix the clean scan below reported one anomaly of 0.051 mm at z 45.73 mm (the
//! prism-base end of position 3's face-0 line) and failed; docs/measurement.md, "Anomalies at
//! the ends of a frame".

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::OnceLock;
use threadgauge::app::replay::{replay, ReplayOptions};
use threadgauge::app::scan::ConnectionReport;
use threadgauge::app::scan_live::{self, ScanOptions, ScanSummary};
use threadgauge::app::simulate::{self, ScanRequest, SimulateOptions};
use threadgauge::sim::scan::ScanRange;
use threadgauge::thread::spec::Dent;

const RIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");

/// The clean scan: its temporary directory (kept for the run) and its summary.
struct CleanScan {
    _tmp: tempfile::TempDir,
    summary: ScanSummary,
}

/// The station's scan of the clean twin box, made once per test binary: positions 30 to 51.2 mm
/// every 5.3 mm (the station's default plan, 30-45.9 mm, plus one position: its 25.4 mm of
/// teeth are just short of the inch a taper interval needs), one frame each, full resolution.
fn clean_scan() -> &'static CleanScan {
    static SCAN: OnceLock<CleanScan> = OnceLock::new();
    SCAN.get_or_init(|| {
        let tmp = tempfile::tempdir().expect("tempdir");
        let mut o = ScanOptions::new(
            "sim".into(),
            "sim".into(),
            RIG.into(),
            tmp.path().join("scan"),
        );
        o.laser = Some("emulator".into());
        o.from_mm = 30.0;
        o.to_mm = 51.2;
        o.step_mm = 5.3;
        o.frames_per_position = 1;
        let summary =
            scan_live::scan(&o, &AtomicBool::new(false), &mut |_| {}).expect("scan on the twin");
        CleanScan { _tmp: tmp, summary }
    })
}

#[test]
fn a_clean_box_scanned_as_the_station_scans_it_has_no_anomaly_and_passes() {
    let s = &clean_scan().summary;
    let c = s.connection.as_ref().expect("the scan stitched");
    let r = &c.result;
    eprintln!(
        "clean: verdict {:?}\n  anomalies {:?}\n  notes {:?}",
        r.verdict, r.anomalies, r.notes
    );
    assert_eq!(s.positions_done, 5, "{s:?}");
    assert!(
        r.anomalies.is_empty(),
        "a clean thread reported anomalies: {:?}",
        r.anomalies
    );
    assert!(r.verdict.no_anomaly);
    // Every element judged, and each passes: the connection passes.
    for (name, v) in [
        ("lead over 1 in", r.verdict.lead_1in),
        ("cumulative lead", r.verdict.lead_cumulative),
        ("taper", r.verdict.taper),
        ("taper over 1 in", r.verdict.taper_1in),
        ("thread height", r.verdict.height),
    ] {
        let v = v.unwrap_or_else(|| panic!("{name} not judged: {:?}", r.notes));
        assert!(v.pass, "{name} fails on a clean box: {v:?}");
    }
    assert!(r.verdict.pass && !r.incomplete, "{:?}", r.notes);
    assert_eq!(s.verdict, "pass");
    // The teeth at both ends of the scanned length (20.3 and 48.3 mm, each seen by one
    // position only) are in the full-crest run that anomalies are looked for in.
    assert!(
        r.figures.full_crest_from_mm < 21.0,
        "{}",
        r.figures.full_crest_from_mm
    );
    assert!(
        r.figures.full_crest_from_mm + r.figures.full_crest_length_mm > 47.5,
        "{} + {}",
        r.figures.full_crest_from_mm,
        r.figures.full_crest_length_mm
    );
}

/// Renders a short scan (`from`..`to` every `step`, one frame per position, no stage error)
/// of the 10-round box with `dents` and replays it with the truth.
fn dented_scan(dir: &Path, from: f64, to: f64, step: f64, dents: Vec<Dent>) -> ConnectionReport {
    let out: PathBuf = dir.join("scan");
    let mut o = SimulateOptions::new(RIG.into(), out.clone());
    o.thread = "api-10rd".into();
    o.connection_errors.dents = dents;
    o.scan = Some(ScanRequest {
        range: ScanRange::Travel {
            from_mm: from,
            to_mm: to,
            step_mm: step,
        },
        ..ScanRequest::full()
    });
    simulate::simulate(&o, |_, _| {}).expect("simulate --scan");
    let rep = replay(
        &ReplayOptions {
            dir: out,
            truth: true,
            ..ReplayOptions::default()
        },
        |_, _, _| {},
    )
    .expect("replay");
    rep.summary.connection.expect("a scan has a connection")
}

#[test]
fn a_dent_on_the_last_full_crest_tooth_at_the_end_of_a_scan_is_found_and_located() {
    let tmp = tempfile::tempdir().expect("tempdir");
    // Two positions, 40.6 and 45.9 mm: the last frame's lines end at the prism base, pipe z
    // 45.9 mm. The dent lies 2.9 mm before that end on face 0's line (azimuth 225 deg), on the
    // last tooth of the full-crest run the scan measures (43.19 mm at azimuth 0, seen by the
    // last position only): the end of the scanned length, where the clean scan's false
    // anomalies were.
    let dent = Dent {
        axial_mm: 43.0,
        azimuth_deg: 225.0,
        depth_mm: 0.10,
        radius_mm: 1.0,
    };
    let c = dented_scan(tmp.path(), 40.6, 45.9, 5.3, vec![dent]);
    let r = &c.result;
    eprintln!(
        "dent: anomalies {:?}\n  full crest {:.2}+{:.2}\n  errors {:?}",
        r.anomalies, r.figures.full_crest_from_mm, r.figures.full_crest_length_mm, c.error
    );
    assert_eq!(r.anomalies.len(), 1, "{:?}", r.anomalies);
    let a = r.anomalies[0];
    // Issue 11: found and located within 1 mm in z and 10 deg in azimuth.
    assert!((a.z_mm - dent.axial_mm).abs() < 1.0, "{a:?}");
    let dphi = ((a.azimuth_deg - dent.azimuth_deg + 180.0).rem_euclid(360.0) - 180.0).abs();
    assert!(dphi < 10.0, "{a:?}");
    assert!(
        a.depth_mm > 0.04,
        "a dent is material towards the axis: {a:?}"
    );
    assert!(!r.verdict.no_anomaly && !r.verdict.pass);
    let e = c.error.as_ref().expect("compared with the truth");
    assert_eq!(e.defects.len(), 1);
    assert!(e.defects[0].is_some(), "{e:?}");
    assert_eq!(e.false_anomalies, 0);
}

#[test]
fn a_scan_replayed_with_a_wrong_distortion_calibration_is_not_passed_and_says_why() {
    let s = &clean_scan().summary;
    let replay_with = |calib: Option<PathBuf>| {
        replay(
            &ReplayOptions {
                dir: s.out.clone(),
                calib,
                ..ReplayOptions::default()
            },
            |_, _, _| {},
        )
        .expect("replay")
    };
    // The capture's own calibration (the twin's true one): no frame suspect, the scan passes.
    let good = replay_with(None);
    let c = good.summary.connection.as_ref().expect("connection");
    let h = c.result.calibration;
    assert_eq!(h.frames_checked, 5, "{h:?}");
    assert_eq!(h.suspect_frames, 0, "{h:?}");
    assert!(h.worst_plane_residual_um < h.limits[0], "{h:?}");
    assert!(c.result.verdict.calibration_ok);
    assert_eq!(good.summary.verdict, "pass", "{:?}", c.result.notes);
    // k1 off by 0.052 in both cameras (issue 11: taper moved by 11 mm/m with no warning).
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut wrong = threadgauge::base::Calibration::load(&s.out.join("calib.json")).expect("calib");
    wrong.left.intrinsics.dist[0] += 0.052;
    wrong.right.intrinsics.dist[0] += 0.052;
    let path = tmp.path().join("wrong-k1.json");
    wrong.save(&path, false).expect("save");
    let bad = replay_with(Some(path));
    let c = bad.summary.connection.as_ref().expect("connection");
    let h = c.result.calibration;
    eprintln!(
        "wrong k1: {h:?}\n  verdict {:?}\n  notes {:?}",
        c.result.verdict, c.result.notes
    );
    assert_eq!(h.frames_checked, 5, "{h:?}");
    assert_eq!(h.suspect_frames, 5, "every frame flags it: {h:?}");
    assert_eq!(bad.summary.calibration_suspect_frames, 5);
    assert!(h.worst_plane_residual_um > h.limits[0], "{h:?}");
    assert!(!c.result.verdict.calibration_ok && !c.result.verdict.pass);
    assert!(c.result.incomplete);
    assert_ne!(bad.summary.verdict, "pass");
    assert!(
        c.result
            .notes
            .iter()
            .any(|n| n.starts_with("calibration suspect on 5 of 5 frames")),
        "{:?}",
        c.result.notes
    );
}
