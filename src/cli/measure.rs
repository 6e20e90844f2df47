//! `threadgauge measure` and `threadgauge replay`: argument parsing and printing of
//! `app::measure` and `app::replay`.

use super::args;
use super::progress::Progress;
use crate::app::measure::{self, MeasureOptions, Pipeline, Setup};
use crate::app::output::Elements;
use crate::app::replay::{self, ReplayFrame, ReplayOptions, ReplaySummary};
use anyhow::Context;
use clap::Args;
use std::path::PathBuf;

/// Arguments of `measure`.
#[derive(Debug, Args)]
pub struct MeasureArgs {
    /// The frame (8- or 16-bit greyscale PNG).
    #[arg(value_parser = args::non_empty_path)]
    pub frame: PathBuf,
    /// Rig, calibration and thread form.
    #[command(flatten)]
    pub setup: MeasureSetup,
    /// Print one JSON line instead of text.
    #[arg(long)]
    pub json: bool,
    /// Write the 3D profiles (probe frame, mm) as a PLY point cloud.
    #[arg(long, value_parser = args::non_empty_path)]
    pub ply: Option<PathBuf>,
    /// Replace an existing --ply file.
    #[arg(long)]
    pub force: bool,
}

/// Rig, calibration and thread form of a measurement (shared by `measure` and `run`).
#[derive(Debug, Args)]
pub struct MeasureSetup {
    /// Rig file (hw/rigs/*.toml; default: the config file's devices.rig).
    #[arg(long, value_parser = args::non_empty_path)]
    pub rig: Option<PathBuf>,
    /// Calibration file (calib.json; default: the config file's devices.calibration).
    #[arg(long, value_parser = args::non_empty_path)]
    pub calib: Option<PathBuf>,
    /// Thread form: api-10rd, api-8rd or buttress (default: devices.thread, else api-10rd).
    #[arg(long, value_parser = args::non_empty_string)]
    pub thread: Option<String>,
}

impl MeasureSetup {
    /// The app layer's setup of these arguments, with the config file's entries for those not
    /// given.
    pub fn to_setup(&self) -> anyhow::Result<Setup> {
        let cfg = super::config()?;
        let rig = cfg
            .rig(self.rig.as_deref())
            .context("no rig: pass --rig FILE or set devices.rig in the config file")?;
        let calib = cfg.calibration(self.calib.as_deref()).context(
            "no calibration: pass --calib FILE or set devices.calibration in the config file",
        )?;
        Ok(Setup {
            rig,
            calib,
            thread: thread_or_default(self.thread.as_deref())?,
        })
    }

    /// The measurement pipeline for this rig, calibration and thread.
    pub fn pipeline(&self) -> anyhow::Result<Pipeline> {
        Ok(self.to_setup()?.pipeline()?)
    }
}

/// The thread form: `flag`, else the config file's devices.thread, else api-10rd.
pub fn thread_or_default(flag: Option<&str>) -> anyhow::Result<String> {
    Ok(
        crate::app::config::Config::device(flag, &super::config()?.file.devices.thread)
            .unwrap_or_else(|| "api-10rd".to_string()),
    )
}

/// Arguments of `replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// Capture directory (manifest.json, frames/).
    #[arg(value_parser = args::non_empty_path)]
    pub dir: PathBuf,
    /// Rig file (default: the rig stored in the manifest).
    #[arg(long, value_parser = args::non_empty_path)]
    pub rig: Option<PathBuf>,
    /// Calibration file (default: the capture's calib.json).
    #[arg(long, value_parser = args::non_empty_path)]
    pub calib: Option<PathBuf>,
    /// Thread form (default: the manifest's, else api-10rd).
    #[arg(long, value_parser = args::non_empty_string)]
    pub thread: Option<String>,
    /// One JSON line per frame and a final summary line.
    #[arg(long)]
    pub json: bool,
    /// Add the error of each parameter against the capture's truth (truth.jsonl or truth.json).
    #[arg(long)]
    pub truth: bool,
    /// Do not subtract the capture's laser-off frames from the laser-on frames after them.
    #[arg(long)]
    pub no_background: bool,
    /// A scan capture: write the stitched surface (pipe frame) as a PLY point cloud.
    #[arg(long, value_parser = args::non_empty_path)]
    pub ply: Option<PathBuf>,
    /// Overwrite an existing PLY file.
    #[arg(long, requires = "ply")]
    pub force: bool,
    /// Record the inspection in the results store.
    #[command(flatten)]
    pub record: super::inspections::RecordArgs,
}

/// Runs `measure`.
pub fn run_measure(args: MeasureArgs) -> anyhow::Result<()> {
    let opts = MeasureOptions {
        frame: args.frame.clone(),
        setup: args.setup.to_setup()?,
        ply: args.ply.clone(),
        force: args.force,
    };
    let r = measure::measure(&opts)?;
    if args.json {
        outln!("{}", serde_json::to_string(&r)?);
    } else {
        outln!("{}", r.text());
        if let Some(m) = &r.margins {
            print_margins(m)?;
        }
    }
    // Nothing measured is a failure (docs/output.md, exit status), with the reasons.
    if r.elements().is_none() {
        let why: Vec<String> = r
            .failures
            .iter()
            .map(|f| format!("face {} at {:?}: {}", f.face, f.stage, f.reason))
            .collect();
        anyhow::bail!(
            "frame {} could not be measured{}",
            args.frame.display(),
            if why.is_empty() {
                String::new()
            } else {
                format!(" ({})", why.join("; "))
            }
        );
    }
    Ok(())
}

fn print_margins(v: &crate::app::measure::Margins) -> std::io::Result<()> {
    for (name, e, unit) in [
        ("lead per inch", &v.lead, "mm"),
        ("thread height", &v.height, "mm"),
        ("taper", &v.taper, "mm/m"),
    ] {
        outln!(
            "  {name}: deviation {:+.4} {unit}, margin to low limit {:.4}, to high limit {:.4}: {}",
            e.deviation,
            e.margin_low,
            e.margin_high,
            if e.pass { "pass" } else { "FAIL" }
        );
    }
    Ok(())
}

fn error_text(e: &Elements) -> String {
    format!(
        "error vs truth: pitch {:+.4} mm, height {:+.4} mm, taper {:+.3} mm/m",
        e.pitch_mm, e.thread_height_mm, e.taper_mm_per_m
    )
}

/// The line `replay` prints for a frame.
fn frame_line(f: &ReplayFrame, json: bool) -> anyhow::Result<String> {
    if json {
        return Ok(serde_json::to_string(f)?);
    }
    Ok(match f {
        ReplayFrame::Measured(r) => {
            let mut s = r.text();
            if let Some(e) = &r.error {
                s.push_str(&format!("\n  {}", error_text(e)));
            }
            s
        }
        ReplayFrame::Background(b) => b.note.clone(),
        ReplayFrame::Failed(e) => e.error.clone(),
    })
}

/// Runs `replay`.
pub fn run_replay(args: ReplayArgs) -> anyhow::Result<()> {
    let opts = ReplayOptions {
        dir: args.dir.clone(),
        rig: args.rig.clone(),
        calib: args.calib.clone(),
        thread: args.thread.clone(),
        truth: args.truth,
        no_background: args.no_background,
        ply: args.ply.clone(),
        force: args.force,
    };
    let record = args.record.options()?;
    let admitted = super::inspections::before_replay(&record, &opts)?;
    let mut bar: Option<Progress> = None;
    let mut print_error: Option<anyhow::Error> = None;
    let report = replay::replay(&opts, |done, n, f| {
        let b = bar.get_or_insert_with(|| Progress::bar(n as u64, "frames", args.json));
        match frame_line(f, args.json) {
            Ok(line) => {
                if let Err(e) = b.println(&line) {
                    print_error.get_or_insert(e.into());
                }
            }
            Err(e) => {
                print_error.get_or_insert(e);
            }
        }
        b.set(done as u64);
    })?;
    if let Some(b) = &bar {
        b.finish();
    }
    // The result is kept before anything else can fail (a closed stdout).
    super::inspections::after_replay(&record, admitted, &report)?;
    if let Some(e) = print_error {
        return Err(e);
    }
    if args.json {
        outln!("{}", serde_json::to_string(&report.summary_line())?);
    } else {
        print_summary(&report.summary)?;
    }
    if report.summary.combined.is_none() {
        anyhow::bail!("no frame of {} could be measured", args.dir.display());
    }
    Ok(())
}

fn print_summary(s: &ReplaySummary) -> std::io::Result<()> {
    let Some(c) = &s.combined else {
        outln!("summary: no frame measured");
        return Ok(());
    };
    outln!(
        "summary over {} of {} frames ({} measured): pitch {:.4} mm (u {:.4}, SD {:.4}), thread height {:.4} mm (u {:.4}, SD {:.4}), taper {:.2} mm/m (u {:.2}, SD {:.2}): {}",
        c.frames_used,
        s.frames,
        s.frames_measured,
        c.pitch_mm,
        c.uncertainty.pitch_mm,
        c.spread.pitch_mm,
        c.thread_height_mm,
        c.uncertainty.thread_height_mm,
        c.spread.thread_height_mm,
        c.taper_mm_per_m,
        c.uncertainty.taper_mm_per_m,
        c.spread.taper_mm_per_m,
        s.verdict
    );
    for r in &c.rejected {
        outln!("  frame {} rejected: {}", r.frame, r.reason);
    }
    print_margins(&c.margins)?;
    if let Some(e) = &s.error {
        outln!("  {}", error_text(e));
    }
    if let Some(c) = &s.connection {
        print_connection(c)?;
    }
    Ok(())
}

/// Text of an element verdict: value, pass/fail and the smaller margin.
fn verdict_text(v: &Option<crate::app::scan::ElementVerdict>, unit: &str) -> String {
    match v {
        Some(v) => format!(
            "{:+.4} {unit} {} (margin {:.4})",
            v.deviation,
            if v.pass { "pass" } else { "FAIL" },
            v.margin_low.min(v.margin_high)
        ),
        None => "not judged".into(),
    }
}

/// Prints the connection of a scan capture.
pub fn print_connection(c: &crate::app::scan::ConnectionReport) -> std::io::Result<()> {
    let r = &c.result;
    let f = &r.figures;
    outln!(
        "connection: {}{}; full-crest threads {:.1} mm from z {:.1} mm, {} teeth stitched from {} positions (registration RMS {:.1} um)",
        if r.verdict.pass { "PASS" } else { "FAIL" },
        if r.incomplete { " (incomplete)" } else { "" },
        f.full_crest_length_mm,
        f.full_crest_from_mm,
        r.teeth.len(),
        r.registration.positions.len(),
        r.registration.rms_um
    );
    outln!(
        "  lead over 1 in (worst): {}",
        verdict_text(&r.verdict.lead_1in, "mm")
    );
    for w in &f.lead_1in {
        outln!(
            "    {:6.1}-{:6.1} mm: {:+.4} mm",
            w.z_from_mm,
            w.z_to_mm,
            w.value
        );
    }
    outln!(
        "  cumulative lead: {}",
        verdict_text(&r.verdict.lead_cumulative, "mm")
    );
    outln!(
        "  taper {:.2} mm/m over the full-crest length: {}",
        f.taper_mm_per_m,
        verdict_text(&r.verdict.taper, "mm/m")
    );
    for w in &f.taper_1in {
        outln!(
            "    {:6.1}-{:6.1} mm: {:.2} mm/m",
            w.z_from_mm,
            w.z_to_mm,
            w.value
        );
    }
    outln!(
        "  thread height (worst tooth): {}",
        verdict_text(&r.verdict.height, "mm")
    );
    outln!("  ovality (largest): {:.4} mm", f.ovality_mm);
    for a in &r.anomalies {
        outln!(
            "  anomaly at z {:.1} mm, azimuth {:.0} deg: {:+.3} mm",
            a.z_mm,
            a.azimuth_deg,
            a.depth_mm
        );
    }
    for n in &r.notes {
        outln!("  note: {n}");
    }
    if let Some(e) = &c.error {
        outln!(
            "  error vs truth: lead 1 in max {:?} mm, cumulative {:?} mm, taper {:?} mm/m, taper 1 in max {:?} mm/m, height RMS {:?} mm, PD max {:?} mm, ovality {:+.4} mm, full-crest length {:+.2} mm",
            e.lead_1in_max_abs_mm,
            e.cumulative_lead_mm,
            e.taper_mm_per_m,
            e.taper_1in_max_abs_mm_per_m,
            e.thread_height_rms_mm,
            e.pitch_diameter_max_abs_mm,
            e.ovality_mm,
            e.full_crest_length_mm
        );
    }
    Ok(())
}
