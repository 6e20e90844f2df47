//! Whole-connection scans of the twin's box (counterbore, full crests, run-out), rendered by
//! `simulate --scan` with the reference stage's errors and replayed with `--truth`: the
//! stitched figures against the box's exact ones.

use std::path::{Path, PathBuf};
use threadgauge::app::replay::{replay, ReplayOptions};
use threadgauge::app::scan::ConnectionReport;
use threadgauge::app::simulate::{self, ScanRequest, SimulateOptions};
use threadgauge::sim::stage::StageErrors;
use threadgauge::thread::connection_form::ConnectionErrors;

const RIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");

/// Renders a full scan of the 10-round box with `errors` into `dir` and replays it.
fn scan(
    dir: &Path,
    errors: ConnectionErrors,
    frames_per_position: u32,
    seed: u64,
) -> ConnectionReport {
    let out: PathBuf = dir.join("scan");
    let mut o = SimulateOptions::new(RIG.into(), out.clone());
    o.thread = "api-10rd".into();
    o.seed = seed;
    o.rotate_deg_per_frame = 5.0;
    o.connection_errors = errors;
    o.scan = Some(ScanRequest {
        frames_per_position,
        stage: StageErrors::reference(seed),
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

fn show(name: &str, c: &ConnectionReport) {
    let e = c.error.as_ref().expect("truth");
    eprintln!(
        "{name}: verdict {:?}\n  errors {e:?}\n  notes {:?}\n  registration rms {:.2} um, corrections {:?}\n  lead {:?}\n  taper {} {:?}\n  full crest {:.2}+{:.2}\n  anomalies {:?}",
        c.result.verdict,
        c.result.notes,
        c.result.registration.rms_um,
        c.result
            .registration
            .positions
            .iter()
            .map(|p| (p.correction_mm * 1e3).round())
            .collect::<Vec<_>>(),
        c.result.figures.lead_1in,
        c.result.figures.taper_mm_per_m,
        c.result.figures.taper_1in,
        c.result.figures.full_crest_from_mm,
        c.result.figures.full_crest_length_mm,
        c.result.anomalies
    );
}

#[test]
fn a_clean_box_scanned_with_the_reference_stage_stitches_to_its_figures() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let c = scan(&tmp.path().join("clean"), ConnectionErrors::default(), 1, 1);
    show("clean", &c);
    let e = c.error.as_ref().expect("compared with the truth");
    let r = &c.result;
    let p = 2.54;
    // Full-crest threads found within a pitch of the box's (10.16 mm, 53.34 mm long).
    assert!(
        (r.figures.full_crest_from_mm - 10.16).abs() < p,
        "{}",
        r.figures.full_crest_from_mm
    );
    assert!(
        e.full_crest_length_mm.abs() <= p + 0.01,
        "{}",
        e.full_crest_length_mm
    );
    // Taper, pitch diameter, height per tooth and ovality (targets 0.15 mm/m, 10 um, 5 um
    // RMS, 10 um; docs/measurement.md has what is met).
    assert!(e.taper_mm_per_m.expect("taper").abs() < 0.5, "{e:?}");
    assert!(e.pitch_diameter_max_abs_mm.expect("pd") < 0.020, "{e:?}");
    assert!(e.thread_height_rms_mm.expect("height") < 0.010, "{e:?}");
    assert!(e.ovality_mm.abs() < 0.020, "{e:?}");
    // Lead: a regression bound, not the 3 um target (missed: docs/measurement.md).
    assert!(e.lead_1in_max_abs_mm.expect("lead") < 0.030, "{e:?}");
    assert!(
        e.cumulative_lead_mm.expect("cumulative").abs() < 0.030,
        "{e:?}"
    );
    // Every element judged and passing.
    let v = r.verdict;
    for (name, el) in [
        ("lead", v.lead_1in),
        ("cumulative", v.lead_cumulative),
        ("taper", v.taper),
        ("taper 1 in", v.taper_1in),
        ("height", v.height),
    ] {
        assert!(el.is_some_and(|x| x.pass), "{name}: {el:?}");
    }
    assert!(r.anomalies.is_empty(), "{:?}", r.anomalies);
}
