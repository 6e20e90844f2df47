//! Whole-connection accuracy on the twin: full scans of a 2-7/8 in box with the reference
//! stage (backlash 30 um, step error 10 um, run-out 20 um), replayed against the truth with the
//! twin's true calibration and with one solved as an instrument's (rendered checkerboards and
//! setting ring), clean and with each deliberate error of issue 11; prints one line per scan
//! and calibration, and a table over the clean scans.
//!
//! `cargo bench --profile test --all-features --bench scan_eval` (SCAN_EVAL_CLEAN = number of
//! clean scans, default 3; SCAN_EVAL_FRAMES = frames per position, default 2; SCAN_EVAL_FORM =
//! api-10rd or api-8rd, default api-10rd; SCAN_EVAL_F = the lens f-number, default 8;
//! SCAN_EVAL_ERRORS=0 for the clean scans only; SCAN_EVAL_KEEP=DIR keeps the scans there and
//! replays, without rendering again, those an earlier run left).

mod common;

use common::or_exit;
use std::path::{Path, PathBuf};
use threadgauge::app::replay::{replay, ReplayOptions};
use threadgauge::app::scan::ConnectionReport;
use threadgauge::app::simulate::{self, ScanRequest, SimulateOptions};
use threadgauge::sim::stage::StageErrors;
use threadgauge::thread::connection_form::{ConnectionErrors, LocalHeight, LocalLead};
use threadgauge::thread::spec::Dent;

const RIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");

/// The reference rig file with its lens at f/`f_number`, written into `dir`.
fn rig_file(dir: &Path, f_number: f64) -> PathBuf {
    let text = or_exit(std::fs::read_to_string(RIG), RIG);
    let line = "f_number = 8.0";
    if !text.contains(line) {
        eprintln!("{RIG}: no `{line}` line to change");
        std::process::exit(1);
    }
    let path = dir.join(format!("rig-f{f_number}.toml"));
    let text = text.replace(line, &format!("f_number = {f_number:.1}"));
    or_exit(std::fs::write(&path, text), "rig file");
    path
}

fn env_u32(name: &str, default: u32) -> u32 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// What a scan is rendered with.
struct Setup<'a> {
    rig: &'a Path,
    f_number: f64,
    form: &'a str,
    fpp: u32,
    /// Calibrations to replay with: the capture's own (None) and files.
    calibs: &'a [Option<PathBuf>],
}

fn scan(
    dir: &std::path::Path,
    setup: &Setup<'_>,
    errors: ConnectionErrors,
    taper_error: f64,
    seed: u64,
) -> Result<Vec<(ConnectionReport, Replayed)>, String> {
    let keep = std::env::var_os("SCAN_EVAL_KEEP").map(PathBuf::from);
    let name = format!(
        "{}-f{}-fpp{}-scan-{seed}",
        setup.form, setup.f_number, setup.fpp
    );
    let out: PathBuf = keep.as_deref().unwrap_or(dir).join(name);
    let reuse = keep.is_some() && out.join("manifest.json").is_file();
    let mut o = SimulateOptions::new(setup.rig.into(), out.clone());
    o.thread = setup.form.into();
    o.seed = seed;
    o.rotate_deg_per_frame = 5.0;
    o.taper_error_mm_per_m = taper_error;
    o.connection_errors = errors;
    o.scan = Some(ScanRequest {
        frames_per_position: setup.fpp,
        stage: StageErrors::reference(seed),
        ..ScanRequest::full()
    });
    if !reuse {
        simulate::simulate(&o, |_, _| {}).map_err(|e| e.to_string())?;
    }
    let mut results = Vec::new();
    for calib in setup.calibs {
        let t = std::time::Instant::now();
        let rep = replay(
            &ReplayOptions {
                dir: out.clone(),
                calib: calib.clone(),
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
        let c = rep
            .summary
            .connection
            .ok_or_else(|| "no connection".to_string())?;
        results.push((c, replayed));
    }
    // Each scan is about 40 MB of PNG: kept only under SCAN_EVAL_KEEP (and replayed from there
    // by a later run with the same form, lens, frames per position and seed).
    if keep.is_none() {
        let _ = std::fs::remove_dir_all(&out);
    }
    Ok(results)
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
    let form = std::env::var("SCAN_EVAL_FORM").unwrap_or_else(|_| "api-10rd".into());
    let f_number = f64::from(env_u32("SCAN_EVAL_F", 8));
    let rig_path = rig_file(tmp.path(), f_number);
    let t = std::time::Instant::now();
    let (solved, info) = common::solved::solved_calibration(&common::solved::rig(f_number));
    let solved_path = tmp.path().join("solved-calib.json");
    or_exit(
        serde_json::to_string_pretty(&solved)
            .map_err(|e| e.to_string())
            .and_then(|j| std::fs::write(&solved_path, j).map_err(|e| e.to_string())),
        "solved calibration",
    );
    println!(
        "{form}, f/{f_number}, {fpp} frames per position; solved calibration in {:.0} s: {info}",
        t.elapsed().as_secs_f64()
    );
    let calibs = [None, Some(solved_path)];
    let names = ["true", "solved"];
    let setup = Setup {
        rig: &rig_path,
        f_number,
        form: &form,
        fpp,
        calibs: &calibs,
    };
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
    // Per calibration, the clean scans' errors.
    let mut clean: [Vec<threadgauge::app::scan::ConnectionErrors>; 2] = [Vec::new(), Vec::new()];
    for (i, (name, e, taper)) in cases.into_iter().enumerate() {
        let t = std::time::Instant::now();
        match scan(tmp.path(), &setup, e, taper, 100 + i as u64) {
            Ok(results) => {
                println!("{name} ({:.0} s):", t.elapsed().as_secs_f64());
                for (k, (c, r)) in results.iter().enumerate() {
                    println!(
                        "  {} calibration: {}\n    {}\n    (replay {:.2} s for {} frames)",
                        names[k],
                        verdicts(c),
                        errors(c),
                        r.seconds,
                        r.frames
                    );
                    replays.push(r.seconds);
                    if (i as u32) < n {
                        if let Some(err) = &c.error {
                            clean[k].push(err.clone());
                        }
                    }
                }
            }
            Err(err) => println!("{name}: error {err}"),
        }
    }
    if !replays.is_empty() {
        replays.sort_by(f64::total_cmp);
        println!(
            "replay of a whole-connection scan: median {:.2} s, max {:.2} s over {} replays (target 2 s)",
            replays[replays.len() / 2],
            replays[replays.len() - 1],
            replays.len()
        );
    }
    print_table(&form, f_number, &names, &clean);
}

/// Largest |x| and mean |x| of the present values, in `scale` units, `digits` decimals.
fn max_mean(v: impl Iterator<Item = Option<f64>>, scale: f64, digits: usize) -> String {
    let v: Vec<f64> = v.flatten().map(|x| x.abs() * scale).collect();
    if v.is_empty() {
        return "n/a".into();
    }
    let max = v.iter().copied().fold(0.0, f64::max);
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    format!("{max:.digits$} / {mean:.digits$}")
}

/// The accuracy table over the clean scans (max / mean of the absolute errors), against the
/// targets of issue 11.
fn print_table(
    form: &str,
    f_number: f64,
    names: &[&str],
    clean: &[Vec<threadgauge::app::scan::ConnectionErrors>],
) {
    println!(
        "\n| {form}, f/{f_number} (max / mean over clean scans) | target | {} |",
        names
            .iter()
            .map(|n| format!("{n} calibration"))
            .collect::<Vec<_>>()
            .join(" | ")
    );
    println!("|---|---|{}", "---|".repeat(names.len()));
    type Row<'a> = (&'a str, &'a str, Box<dyn Fn(&Errs) -> Option<f64>>, f64);
    type Errs = threadgauge::app::scan::ConnectionErrors;
    let rows: Vec<Row> = vec![
        (
            "lead per 1 in window, um",
            "3",
            Box::new(|e: &Errs| e.lead_1in_max_abs_mm),
            1e3,
        ),
        (
            "cumulative lead, um",
            "5",
            Box::new(|e: &Errs| e.cumulative_lead_mm),
            1e3,
        ),
        (
            "taper over the full crests, mm/m",
            "0.15",
            Box::new(|e: &Errs| e.taper_mm_per_m),
            1.0,
        ),
        (
            "taper per 1 in interval, mm/m",
            "0.5",
            Box::new(|e: &Errs| e.taper_1in_max_abs_mm_per_m),
            1.0,
        ),
        (
            "thread height per tooth (RMS), um",
            "5",
            Box::new(|e: &Errs| e.thread_height_rms_mm),
            1e3,
        ),
        (
            "pitch diameter, um",
            "10",
            Box::new(|e: &Errs| e.pitch_diameter_max_abs_mm),
            1e3,
        ),
        (
            "ovality, um",
            "10",
            Box::new(|e: &Errs| Some(e.ovality_mm)),
            1e3,
        ),
        (
            "full-crest length, mm",
            "one pitch",
            Box::new(|e: &Errs| Some(e.full_crest_length_mm)),
            1.0,
        ),
        (
            "false anomalies",
            "0",
            Box::new(|e: &Errs| Some(e.false_anomalies as f64)),
            1.0,
        ),
    ];
    for (label, target, get, scale) in &rows {
        let cells: Vec<String> = clean
            .iter()
            .map(|v| max_mean(v.iter().map(get), *scale, if *scale == 1.0 { 3 } else { 1 }))
            .collect();
        println!("| {label} | {target} | {} |", cells.join(" | "));
    }
    println!(
        "| scans | | {} |",
        clean
            .iter()
            .map(|v| v.len().to_string())
            .collect::<Vec<_>>()
            .join(" | ")
    );
}
