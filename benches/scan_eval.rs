//! Whole-connection accuracy on the twin: full scans of the 10-round box with the reference
//! stage (backlash 30 um, step error 10 um, run-out 20 um), replayed against the truth, clean
//! and with each deliberate error of issue 11; prints one line per scan and a summary.
//!
//! `cargo bench --profile test --all-features --bench scan_eval` (SCAN_EVAL_CLEAN = number of
//! clean scans, default 3; SCAN_EVAL_FRAMES = frames per position, default 2).

use std::path::PathBuf;
use threadgauge::app::replay::{replay, ReplayOptions};
use threadgauge::app::scan::ConnectionReport;
use threadgauge::app::simulate::{self, ScanRequest, SimulateOptions};
use threadgauge::sim::stage::StageErrors;
use threadgauge::thread::connection_form::{ConnectionErrors, LocalHeight, LocalLead};
use threadgauge::thread::spec::Dent;

const RIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");

fn env_u32(name: &str, default: u32) -> u32 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn scan(
    dir: &std::path::Path,
    errors: ConnectionErrors,
    taper_error: f64,
    fpp: u32,
    seed: u64,
) -> Result<(ConnectionReport, Replayed), String> {
    let out: PathBuf = dir.join(format!("scan-{seed}"));
    let mut o = SimulateOptions::new(RIG.into(), out.clone());
    o.thread = "api-10rd".into();
    o.seed = seed;
    o.rotate_deg_per_frame = 5.0;
    o.taper_error_mm_per_m = taper_error;
    o.connection_errors = errors;
    o.scan = Some(ScanRequest {
        frames_per_position: fpp,
        stage: StageErrors::reference(seed),
        ..ScanRequest::full()
    });
    simulate::simulate(&o, |_, _| {}).map_err(|e| e.to_string())?;
    let t = std::time::Instant::now();
    let rep = replay(
        &ReplayOptions {
            dir: out,
            truth: true,
            ..ReplayOptions::default()
        },
        |_, _, _| {},
    )
    .map_err(|e| e.to_string())?;
    let replayed = Replayed {
        seconds: t.elapsed().as_secs_f64(),
        frames: rep.summary.frames,
    };
    rep.summary
        .connection
        .map(|c| (c, replayed))
        .ok_or_else(|| "no connection".to_string())
}

/// How long the replay of a whole-connection scan took (frames decoded, measured, stitched).
struct Replayed {
    seconds: f64,
    frames: usize,
}

fn verdicts(c: &ConnectionReport) -> String {
    let v = c.result.verdict;
    let f = |x: Option<threadgauge::app::scan::ElementVerdict>| match x {
        Some(x) if x.pass => "pass",
        Some(_) => "FAIL",
        None => "n/a",
    };
    format!(
        "lead1in {} cum {} taper {} taper1in {} height {} anomalies {}",
        f(v.lead_1in),
        f(v.lead_cumulative),
        f(v.taper),
        f(v.taper_1in),
        f(v.height),
        c.result.anomalies.len()
    )
}

fn errors(c: &ConnectionReport) -> String {
    match &c.error {
        Some(e) => format!(
            "lead1in max {:.1} um, cum {:.1} um, taper {:.3} mm/m, taper1in max {:.3} mm/m, height RMS {:.1} um, PD max {:.1} um, ovality {:.1} um, full-crest length {:+.2} mm, defects {:?}, false anomalies {}",
            e.lead_1in_max_abs_mm.unwrap_or(f64::NAN) * 1e3,
            e.cumulative_lead_mm.unwrap_or(f64::NAN) * 1e3,
            e.taper_mm_per_m.unwrap_or(f64::NAN),
            e.taper_1in_max_abs_mm_per_m.unwrap_or(f64::NAN),
            e.thread_height_rms_mm.unwrap_or(f64::NAN) * 1e3,
            e.pitch_diameter_max_abs_mm.unwrap_or(f64::NAN) * 1e3,
            e.ovality_mm * 1e3,
            e.full_crest_length_mm,
            e.defects,
            e.false_anomalies
        ),
        None => "no truth".into(),
    }
}

fn main() {
    let tmp = match tempfile::tempdir() {
        Ok(t) => t,
        Err(e) => {
            eprintln!("tempdir: {e}");
            return;
        }
    };
    let fpp = env_u32("SCAN_EVAL_FRAMES", 2);
    let n = env_u32("SCAN_EVAL_CLEAN", 3);
    // SCAN_EVAL_ERRORS=0: the clean scans only (e.g. for the replay time).
    let with_errors = env_u32("SCAN_EVAL_ERRORS", 1) != 0;
    let mut cases: Vec<(String, ConnectionErrors, f64)> = (0..n)
        .map(|i| (format!("clean {i}"), ConnectionErrors::default(), 0.0))
        .collect();
    cases.push((
        "cumulative lead +0.15 mm".into(),
        ConnectionErrors {
            lead_drift_mm: 0.15,
            ..ConnectionErrors::default()
        },
        0.0,
    ));
    cases.push((
        "lead +0.10 mm/in in one inch".into(),
        ConnectionErrors {
            local_lead: Some(LocalLead {
                from_mm: 20.0,
                error_mm_per_in: 0.10,
            }),
            ..ConnectionErrors::default()
        },
        0.0,
    ));
    cases.push(("taper +8 mm/m".into(), ConnectionErrors::default(), 8.0));
    cases.push((
        "height -0.15 mm over three teeth".into(),
        ConnectionErrors {
            local_height: Some(LocalHeight {
                from_mm: 30.0,
                to_mm: 36.5,
                delta_mm: -0.15,
            }),
            ..ConnectionErrors::default()
        },
        0.0,
    ));
    cases.push((
        "dent 0.10 mm at z 35, 50 deg".into(),
        ConnectionErrors {
            dents: vec![Dent {
                axial_mm: 35.0,
                azimuth_deg: 50.0,
                depth_mm: 0.10,
                radius_mm: 1.0,
            }],
            ..ConnectionErrors::default()
        },
        0.0,
    ));
    if !with_errors {
        cases.truncate(n as usize);
    }
    let mut replays = Vec::new();
    for (i, (name, e, taper)) in cases.into_iter().enumerate() {
        let t = std::time::Instant::now();
        match scan(tmp.path(), e, taper, fpp, 100 + i as u64) {
            Ok((c, r)) => {
                println!(
                    "{name}: {}\n    {}\n    ({:.0} s; replay {:.2} s for {} frames)",
                    verdicts(&c),
                    errors(&c),
                    t.elapsed().as_secs_f64(),
                    r.seconds,
                    r.frames
                );
                replays.push(r.seconds);
            }
            Err(err) => println!("{name}: error {err}"),
        }
    }
    if !replays.is_empty() {
        replays.sort_by(f64::total_cmp);
        println!(
            "replay of a whole-connection scan: median {:.2} s, max {:.2} s over {} scans (target 2 s)",
            replays[replays.len() / 2],
            replays[replays.len() - 1],
            replays.len()
        );
    }
}
