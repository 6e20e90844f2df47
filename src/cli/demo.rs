//! `threadgauge demo`: the newcomer's first command. Renders one capture of the reference rig
//! with the digital twin into a fresh directory (`app::demo`) and says what it wrote and how to
//! look at it.

use super::args;
use super::progress::Progress;
use crate::app::demo::{self, DemoOptions, DemoReport};
use clap::Args;
use std::path::PathBuf;

/// Arguments of `demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Where to write the capture (default: a new directory under the system temp dir); a
    /// directory that exists and is not empty is kept unless --force.
    #[arg(long, value_parser = args::non_empty_path)]
    pub out: Option<PathBuf>,
    /// Replace what --out holds.
    #[arg(long)]
    pub force: bool,
    /// Seed of noise and speckle.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Print the result as JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Runs `demo`.
pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    let opts = DemoOptions {
        out: args.out.clone(),
        force: args.force,
        seed: args.seed,
    };
    if !args.json {
        outln!("threadgauge demo: rendering one frame of the reference probe in a 2-7/8 in API 10-round box");
    }
    let spinner = Progress::spinner("rendering and measuring", args.json);
    let r = demo::run(&opts)?;
    spinner.finish();
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print_text(&r)?;
    }
    if r.measured.elements().is_none() {
        anyhow::bail!("the demo frame {} could not be measured", r.frame_file);
    }
    Ok(())
}

fn print_text(r: &DemoReport) -> std::io::Result<()> {
    outln!("rendered in {:.1} s; wrote:", r.render_s);
    outln!(
        "  {}  the rig (camera, mirrors, prism, laser, placement)",
        r.rig_file
    );
    outln!(
        "  {}/manifest.json  frames, camera settings, laser state",
        r.capture
    );
    outln!(
        "  {}  the camera frame: 4 laser tooth profiles per sensor half",
        r.frame_file
    );
    outln!(
        "  {}/truth.jsonl true pitch, height, taper, 3D profiles and image centrelines",
        r.capture
    );
    outln!(
        "  {}/calib.json  the exact calibration of this rig",
        r.capture
    );
    let t = &r.truth;
    outln!(
        "truth: pitch {:.4} mm, thread height {:.4} mm, taper {:.2} mm/m",
        t.pitch_mm,
        t.thread_height_mm,
        t.taper_mm_per_m
    );
    let m = &r.measured;
    match m.elements() {
        Some(e) => {
            outln!(
                "measured from the frame ({:.1} ms):",
                m.timing_us.total / 1000.0
            );
            outln!(
                "  {:<14} {:>10} {:>10} {:>10}",
                "",
                "measured",
                "truth",
                "error"
            );
            for (name, m, tr, unit) in [
                ("pitch", e.pitch_mm, t.pitch_mm, "mm"),
                (
                    "thread height",
                    e.thread_height_mm,
                    t.thread_height_mm,
                    "mm",
                ),
                ("taper", e.taper_mm_per_m, t.taper_mm_per_m, "mm/m"),
            ] {
                outln!("  {name:<14} {m:>10.4} {tr:>10.4} {:>+10.4} {unit}", m - tr);
            }
            outln!(
                "  verdict: {} (lead error {:+.4} mm/in, {} teeth)",
                m.verdict,
                m.lead_error_per_inch_mm.unwrap_or(f64::NAN),
                m.teeth
            );
        }
        None => outln!("the frame could not be measured"),
    }
    for f in &m.failures {
        outln!("  face {} failed at {:?}: {}", f.face, f.stage, f.reason);
    }
    outln!(
        "measure it yourself:  threadgauge replay {} --truth",
        r.capture
    );
    outln!(
        "look at the frame with any image viewer, e.g.  xdg-open {}",
        r.frame_file
    );
    outln!("render your own:  threadgauge simulate --rig {} --thread api-8rd --frames 8 --rotate-deg-per-frame 5 --out DIR", r.rig_file);
    Ok(())
}
