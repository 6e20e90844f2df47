//! `threadgauge measure` and `threadgauge replay`: the measurement pipeline on frames.

use crate::base::Calibration;
use crate::base::LaserState;
use crate::capture::{read_frame, Capture, Truth};
use crate::thread::params::{combine_frames, ThreadNominal, Verdict};
use crate::vision::pipeline::{FrameResult, FrameView, Pipeline, PipelineOptions};
use anyhow::{bail, Context};
use clap::Args;
use serde_json::{json, Value};
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `measure`.
#[derive(Debug, Args)]
pub struct MeasureArgs {
    /// The frame (8- or 16-bit greyscale PNG).
    pub frame: PathBuf,
    /// Rig, calibration and thread form.
    #[command(flatten)]
    pub setup: MeasureSetup,
    /// Print one JSON line instead of text.
    #[arg(long)]
    pub json: bool,
    /// Write the 3D profiles (probe frame, mm) as a PLY point cloud.
    #[arg(long)]
    pub ply: Option<PathBuf>,
    /// Replace an existing --ply file.
    #[arg(long)]
    pub force: bool,
}

/// Rig, calibration and thread form of a measurement (shared by `measure` and `run`).
#[derive(Debug, Args)]
pub struct MeasureSetup {
    /// Rig file (hw/rigs/*.toml).
    #[arg(long)]
    pub rig: PathBuf,
    /// Calibration file (calib.json).
    #[arg(long)]
    pub calib: PathBuf,
    /// Thread form: api-10rd, api-8rd or buttress.
    #[arg(long, default_value = "api-10rd")]
    pub thread: String,
}

impl MeasureSetup {
    /// The measurement pipeline for this rig, calibration and thread.
    pub fn pipeline(&self) -> anyhow::Result<Pipeline> {
        let rig = crate::optics::load_rig(&self.rig)?;
        let calib = Calibration::load(&self.calib)?;
        let nominal = thread_nominal(&self.thread)?;
        Pipeline::new(&calib, &rig, &nominal, PipelineOptions::default()).with_context(|| {
            format!(
                "setting up the measurement for rig {} and calibration {}",
                self.rig.display(),
                self.calib.display()
            )
        })
    }
}

/// Arguments of `replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// Capture directory (manifest.json, frames/).
    pub dir: PathBuf,
    /// Rig file (default: the rig stored in the manifest).
    #[arg(long)]
    pub rig: Option<PathBuf>,
    /// Calibration file (default: the capture's calib.json).
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Thread form (default: the manifest's, else api-10rd).
    #[arg(long)]
    pub thread: Option<String>,
    /// One JSON line per frame and a final summary line.
    #[arg(long)]
    pub json: bool,
    /// Add the error of each parameter against the capture's truth.json.
    #[arg(long)]
    pub truth: bool,
    /// Do not subtract the capture's laser-off frames from the laser-on frames after them.
    #[arg(long)]
    pub no_background: bool,
}

/// The nominal thread for a form name.
pub fn thread_nominal(name: &str) -> anyhow::Result<ThreadNominal> {
    match crate::thread::spec::ThreadForm::parse(name) {
        Ok(form) => Ok(ThreadNominal::from_spec(form.spec())),
        Err(e) => bail!("--thread {name}: {e}"),
    }
}

/// JSON of one frame's result (the keys of issue 3).
pub fn frame_json(frame: u64, res: &FrameResult, decode_us: f64) -> Value {
    let sections: Vec<Value> = res
        .sections
        .iter()
        .map(|s| {
            json!({
                "faces": s.faces,
                "pitch_mm": s.pitch_mm,
                "lead_error_per_inch_mm": s.lead_error_per_inch_mm,
                "teeth": s.teeth,
                "per_tooth_pitch_mm": s.per_tooth_pitch_mm,
                "thread_height_mm": s.thread_height_mm,
                "taper_mm_per_m": s.taper_mm_per_m,
                "pitch_diameter_mm": s.pitch_diameter_mm,
                "meridian_tilt_deg": s.meridian_tilt_deg,
                "uncertainty": {
                    "pitch_mm": s.u_pitch_mm,
                    "thread_height_mm": s.u_thread_height_mm,
                    "taper_mm_per_m": s.u_taper_mm_per_m,
                },
                "walls": s.walls.iter().map(|w| json!({
                    "pitch_mm": w.pitch_mm,
                    "thread_height_mm": w.thread_height_mm,
                    "half_taper": w.slope,
                    "rms_um": w.rms_um,
                    "points": w.points_used,
                    "teeth": w.tooth_z_mm.len(),
                    "pitch_fitted": w.pitch_fitted,
                    "crest_flat_fitted": w.crest_flat_fitted,
                })).collect::<Vec<_>>(),
            })
        })
        .collect();
    let t = &res.timing;
    let timing = json!({
        "decode": decode_us,
        "extract": t.extract,
        "stereo": t.stereo,
        "triangulate": t.triangulate,
        "params": t.params,
        "total": t.total,
    });
    let failures: Vec<Value> = res
        .failures
        .iter()
        .map(|f| json!({"face": f.face, "stage": f.stage, "reason": f.reason}))
        .collect();
    match &res.params {
        Some(p) => json!({
            "frame": frame,
            "pitch_mm": p.pitch_mm,
            "lead_error_per_inch_mm": p.lead_error_per_inch_mm,
            "teeth": p.teeth,
            "thread_height_mm": p.thread_height_mm,
            "taper_mm_per_m": p.taper_mm_per_m,
            "uncertainty": {
                "pitch_mm": p.u_pitch_mm,
                "thread_height_mm": p.u_thread_height_mm,
                "taper_mm_per_m": p.u_taper_mm_per_m,
            },
            "verdict": p.verdict.as_str(),
            "margins": p.verdict,
            "sections": sections,
            "failures": failures,
            "timing_us": timing,
        }),
        None => json!({
            "frame": frame,
            "pitch_mm": null,
            "lead_error_per_inch_mm": null,
            "teeth": 0,
            "thread_height_mm": null,
            "taper_mm_per_m": null,
            "verdict": "no measurement",
            "sections": sections,
            "failures": failures,
            "timing_us": timing,
        }),
    }
}

/// One-line text of one frame's result.
pub fn frame_text(frame: u64, res: &FrameResult) -> String {
    let mut s = match &res.params {
        Some(p) => format!(
            "frame {frame}: pitch {:.4} mm (lead error {:+.4} mm/in, {} teeth), height {:.4} mm, taper {:.2} mm/m: {} ({:.0} us)",
            p.pitch_mm,
            p.lead_error_per_inch_mm,
            p.teeth,
            p.thread_height_mm,
            p.taper_mm_per_m,
            p.verdict.as_str(),
            res.timing.total
        ),
        None => format!("frame {frame}: no section measured"),
    };
    for f in &res.failures {
        s.push_str(&format!(
            "\n  face {} failed at {:?}: {}",
            f.face, f.stage, f.reason
        ));
    }
    s
}

/// Prints why a frame of a replay was not measured (a JSON line with `--json`); the replay
/// goes on with the next frame.
fn report_frame_error(json: bool, seq: u64, e: &dyn std::fmt::Display) -> std::io::Result<()> {
    let msg = format!("frame {seq}: {e}");
    if json {
        writeln!(
            std::io::stdout().lock(),
            "{}",
            json!({"frame": seq, "error": msg})
        )
    } else {
        writeln!(std::io::stdout().lock(), "{msg}")
    }
}

/// Runs `measure`.
pub fn run_measure(args: MeasureArgs) -> anyhow::Result<()> {
    if let Some(ply) = &args.ply {
        if ply.exists() && !args.force {
            anyhow::bail!(
                "PLY file {} exists: refusing to overwrite it (pass --force to replace it)",
                ply.display()
            );
        }
    }
    let mut pipe = args.setup.pipeline()?;
    let t = Instant::now();
    let img = read_frame(&args.frame)?;
    let decode_us = t.elapsed().as_secs_f64() * 1e6;
    let res = pipe
        .measure_frame(&img)
        .with_context(|| format!("frame {}", args.frame.display()))?;
    if let Some(ply) = &args.ply {
        write_profiles(&pipe, ply)?;
    }
    if args.json {
        println!("{}", frame_json(0, &res, decode_us));
    } else {
        println!("{}", frame_text(0, &res));
        if let Some(p) = &res.params {
            print_verdict(&p.verdict);
        }
    }
    Ok(())
}

fn write_profiles(pipe: &Pipeline, path: &Path) -> anyhow::Result<()> {
    let profiles: Vec<(u8, &[[f64; 3]])> = (0..4u8).map(|k| (k, pipe.profile(k))).collect();
    crate::vision::triangulate::write_ply(path, &profiles)
        .with_context(|| format!("cannot write PLY {}", path.display()))
}

fn print_verdict(v: &Verdict) {
    for (name, e, unit) in [
        ("lead per inch", &v.lead, "mm"),
        ("thread height", &v.height, "mm"),
        ("taper", &v.taper, "mm/m"),
    ] {
        println!(
            "  {name}: deviation {:+.4} {unit}, margin to low limit {:.4}, to high limit {:.4}: {}",
            e.deviation,
            e.margin_low,
            e.margin_high,
            if e.pass { "pass" } else { "FAIL" }
        );
    }
}

/// Runs `replay`.
pub fn run_replay(args: ReplayArgs) -> anyhow::Result<()> {
    let cap = Capture::open(&args.dir)?;
    let rig = match (&args.rig, &cap.manifest.rig) {
        (Some(p), _) => crate::optics::load_rig(p)?,
        (None, Some(r)) => r.clone(),
        (None, None) => bail!(
            "capture {}: the manifest holds no rig: pass --rig FILE",
            args.dir.display()
        ),
    };
    let calib_path = match (&args.calib, cap.calib_path()) {
        (Some(p), _) => p.clone(),
        (None, Some(p)) => p,
        (None, None) => bail!(
            "capture {}: no calib.json in the capture: pass --calib FILE",
            args.dir.display()
        ),
    };
    let calib = Calibration::load(&calib_path)?;
    let thread = args
        .thread
        .clone()
        .or_else(|| cap.manifest.thread.clone())
        .unwrap_or_else(|| "api-10rd".into());
    let nominal = thread_nominal(&thread)?;
    let truth: Option<Truth> = if args.truth {
        let p = cap.truth_path().with_context(|| {
            format!("--truth: capture {} has no truth.json", args.dir.display())
        })?;
        Some(crate::capture::read_json(&p)?)
    } else {
        None
    };
    let mut pipe = Pipeline::new(&calib, &rig, &nominal, PipelineOptions::default())?;
    let n = cap.manifest.frames.len();
    let progress = std::io::stderr().is_terminal();
    let mut results = Vec::with_capacity(n);
    let mut seqs = Vec::with_capacity(n);
    let mut background: Option<u64> = None;
    let mut backgrounds = 0usize;
    let mut totals = Vec::with_capacity(n);
    let stdout = std::io::stdout();
    for (i, rec) in cap.manifest.frames.iter().enumerate() {
        if progress {
            let done = 30 * i / n.max(1);
            eprint!(
                "\r[{}{}] {}/{} frames",
                "#".repeat(done),
                " ".repeat(30 - done),
                i,
                n
            );
        }
        let t = Instant::now();
        let img = match cap.read_frame(rec) {
            Ok(img) => img,
            Err(e) => {
                report_frame_error(args.json, rec.seq, &e)?;
                results.push(None);
                seqs.push(rec.seq);
                continue;
            }
        };
        let decode_us = t.elapsed().as_secs_f64() * 1e6;
        if rec.laser == LaserState::Off && !args.no_background {
            // A laser-off frame: the ambient background of the laser-on frames after it.
            let set = FrameView::of(&img).and_then(|v| pipe.set_background(Some(&v)));
            let used = set.is_ok();
            let msg = match set {
                Ok(()) => {
                    background = Some(rec.seq);
                    format!(
                        "frame {}: laser off, background for the frames after it",
                        rec.seq
                    )
                }
                Err(e) => format!(
                    "frame {}: laser off, not usable as background: {e}",
                    rec.seq
                ),
            };
            backgrounds += used as usize;
            if args.json {
                let v = json!({"frame": rec.seq, "laser": "off", "background": used, "note": msg});
                writeln!(stdout.lock(), "{v}")?;
            } else {
                writeln!(stdout.lock(), "{msg}")?;
            }
            continue;
        }
        let res = match pipe.measure_frame(&img) {
            Ok(r) => r,
            Err(e) => {
                report_frame_error(args.json, rec.seq, &e)?;
                results.push(None);
                seqs.push(rec.seq);
                continue;
            }
        };
        totals.push(res.timing.total);
        let mut line = if args.json {
            let mut v = frame_json(rec.seq, &res, decode_us);
            v["background_frame"] = json!(background);
            v.to_string()
        } else {
            frame_text(rec.seq, &res)
        };
        if let (Some(tr), Some(p)) = (&truth, &res.params) {
            let err = json!({
                "pitch_mm": p.pitch_mm - tr.pitch_mm,
                "thread_height_mm": p.thread_height_mm - tr.thread_height_mm,
                "taper_mm_per_m": p.taper_mm_per_m - tr.taper_mm_per_m,
            });
            if args.json {
                let mut v: Value = serde_json::from_str(&line)?;
                v["error"] = err;
                line = v.to_string();
            } else {
                line.push_str(&format!(
                    "\n  error vs truth: pitch {:+.4} mm, height {:+.4} mm, taper {:+.3} mm/m",
                    p.pitch_mm - tr.pitch_mm,
                    p.thread_height_mm - tr.thread_height_mm,
                    p.taper_mm_per_m - tr.taper_mm_per_m
                ));
            }
        }
        writeln!(stdout.lock(), "{line}")?;
        results.push(res.params);
        seqs.push(rec.seq);
    }
    if progress {
        eprintln!("\r[{}] {n}/{n} frames", "#".repeat(30));
    }
    let summary = combine_frames(&results, &nominal);
    let mut sv = match &summary {
        Some(s) => json!({
            "frames": s.frames,
            "frames_measured": s.measured,
            "frames_used": s.used,
            "background_frames": backgrounds,
            "pitch_mm": s.pitch.value,
            "lead_error_per_inch_mm": crate::thread::params::lead_error_per_inch(s.pitch.value, nominal.form.pitch_mm),
            "teeth": s.teeth,
            "thread_height_mm": s.thread_height.value,
            "taper_mm_per_m": s.taper.value,
            "verdict": s.verdict.as_str(),
            "margins": s.verdict,
            "spread": {
                "pitch_mm": s.pitch.spread,
                "thread_height_mm": s.thread_height.spread,
                "taper_mm_per_m": s.taper.spread,
            },
            "uncertainty": {
                "pitch_mm": s.pitch.u,
                "thread_height_mm": s.thread_height.u,
                "taper_mm_per_m": s.taper.u,
            },
            "rejected": s.rejected.iter().map(|r| json!({
                "frame": seqs.get(r.index).copied().unwrap_or(r.index as u64),
                "reason": r.reason,
            })).collect::<Vec<_>>(),
            "median_total_us": crate::base::stats::median(&mut totals),
        }),
        None => json!({"frames": n, "frames_measured": 0, "verdict": "no measurement"}),
    };
    if let (Some(tr), Some(s)) = (&truth, &summary) {
        sv["error"] = json!({
            "pitch_mm": s.pitch.value - tr.pitch_mm,
            "thread_height_mm": s.thread_height.value - tr.thread_height_mm,
            "taper_mm_per_m": s.taper.value - tr.taper_mm_per_m,
        });
        sv["truth"] = json!({
            "pitch_mm": tr.pitch_mm,
            "thread_height_mm": tr.thread_height_mm,
            "taper_mm_per_m": tr.taper_mm_per_m,
        });
    }
    if args.json {
        println!("{}", json!({ "summary": sv }));
    } else {
        match &summary {
            Some(s) => {
                println!(
                    "summary over {} of {} frames ({} measured): pitch {:.4} mm (u {:.4}, SD {:.4}), thread height {:.4} mm (u {:.4}, SD {:.4}), taper {:.2} mm/m (u {:.2}, SD {:.2}): {}",
                    s.used,
                    s.frames,
                    s.measured,
                    s.pitch.value,
                    s.pitch.u,
                    s.pitch.spread,
                    s.thread_height.value,
                    s.thread_height.u,
                    s.thread_height.spread,
                    s.taper.value,
                    s.taper.u,
                    s.taper.spread,
                    s.verdict.as_str()
                );
                for r in &s.rejected {
                    println!(
                        "  frame {} rejected: {}",
                        seqs.get(r.index).copied().unwrap_or(r.index as u64),
                        r.reason
                    );
                }
                print_verdict(&s.verdict);
                if !sv["error"].is_null() {
                    println!("  error vs truth: {}", sv["error"]);
                }
            }
            None => println!("summary: no frame measured"),
        }
    }
    if summary.is_none() {
        bail!("no frame of {} could be measured", args.dir.display());
    }
    Ok(())
}
