//! `threadgauge demo`: the newcomer's first command. Renders one capture of the reference rig
//! with the digital twin into a fresh directory and says what it wrote and how to look at it.

use super::simulate::{build_simulator, LaserArg, PipeArg, SimulateArgs};
use crate::sim::{write_capture, LaserMode};
use anyhow::Context;
use clap::Args;
use std::path::PathBuf;

use crate::base::rig::REFERENCE_RIG_TOML as REFERENCE_RIG;

/// Arguments of `demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Where to write the capture (default: a new directory under the system temp dir).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Seed of noise and speckle.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// Runs `demo`.
pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    let out = match args.out {
        Some(o) => o,
        None => {
            let stamp = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_millis())
                .unwrap_or(0);
            std::env::temp_dir().join(format!("threadgauge-demo-{}-{stamp}", std::process::id()))
        }
    };
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let rig_path = out.join("reference-rig.toml");
    crate::base::write_atomic(&rig_path, REFERENCE_RIG.as_bytes())
        .with_context(|| format!("writing {}", rig_path.display()))?;
    let capture = out.join("capture");
    let sim_args = SimulateArgs {
        rig: rig_path.clone(),
        thread: "api-10rd".into(),
        frames: 1,
        seed: args.seed,
        noise: 2.0,
        offset_mm: None,
        tilt_deg: None,
        lead_error_mm_per_in: 0.0,
        taper_error_mm_per_m: 0.0,
        height_error_mm: 0.0,
        dent_mm: None,
        rotate_deg_per_frame: 0.0,
        laser: LaserArg::On,
        pipe: PipeArg::P278,
        target: None,
        ring: None,
        out: capture.clone(),
    };
    println!("threadgauge demo: rendering one frame of the reference probe in a 2-7/8 in API 10-round box");
    let t0 = std::time::Instant::now();
    let sim = build_simulator(&sim_args)?;
    write_capture(&sim, &capture, 1, LaserMode::On, |_| {})
        .with_context(|| format!("writing capture {}", capture.display()))?;
    let t = sim.thread();
    println!("rendered in {:.1} s; wrote:", t0.elapsed().as_secs_f64());
    println!(
        "  {}  the rig (camera, mirrors, prism, laser, placement)",
        rig_path.display()
    );
    println!(
        "  {}/manifest.json  frames, camera settings, laser state",
        capture.display()
    );
    println!(
        "  {}/frames/000000.png  the camera frame: 4 laser tooth profiles per sensor half",
        capture.display()
    );
    println!(
        "  {}/truth.json  true pitch, height, taper, 3D profiles and image centrelines",
        capture.display()
    );
    println!(
        "  {}/calib.json  the exact calibration of this rig",
        capture.display()
    );
    println!(
        "truth: pitch {:.4} mm, thread height {:.4} mm, taper {:.2} mm/m",
        t.pitch_mm(),
        t.thread_height_mm(),
        t.taper_mm_per_m()
    );
    // Measure the frame with the pipeline, as `threadgauge replay` would.
    let cap = crate::capture::Capture::open(&capture)?;
    let calib = crate::base::Calibration::load(&capture.join("calib.json"))?;
    let nominal = crate::thread::params::ThreadNominal::from_spec(t.spec.form.spec());
    let mut pipe = crate::vision::pipeline::Pipeline::new(
        &calib,
        sim.rig(),
        &nominal,
        crate::vision::pipeline::PipelineOptions::default(),
    )?;
    let rec = cap
        .manifest
        .frames
        .first()
        .context("the demo capture holds no frame")?;
    let img = cap.read_frame(rec)?;
    let res = pipe.measure_frame(&img)?;
    match &res.params {
        Some(p) => {
            println!(
                "measured from the frame ({:.1} ms):",
                res.timing.total / 1000.0
            );
            println!(
                "  {:<14} {:>10} {:>10} {:>10}",
                "", "measured", "truth", "error"
            );
            for (name, m, tr, unit) in [
                ("pitch", p.pitch_mm, t.pitch_mm(), "mm"),
                (
                    "thread height",
                    p.thread_height_mm,
                    t.thread_height_mm(),
                    "mm",
                ),
                ("taper", p.taper_mm_per_m, t.taper_mm_per_m(), "mm/m"),
            ] {
                println!("  {name:<14} {m:>10.4} {tr:>10.4} {:>+10.4} {unit}", m - tr);
            }
            println!(
                "  verdict: {} (lead error {:+.4} mm/in, {} teeth)",
                p.verdict.as_str(),
                p.lead_error_per_inch_mm,
                p.teeth
            );
        }
        None => println!("the frame could not be measured"),
    }
    for f in &res.failures {
        println!("  face {} failed at {:?}: {}", f.face, f.stage, f.reason);
    }
    println!(
        "measure it yourself:  threadgauge replay {} --truth",
        capture.display()
    );
    println!(
        "look at the frame with any image viewer, e.g.  xdg-open {}/frames/000000.png",
        capture.display()
    );
    println!("render your own:  threadgauge simulate --rig {} --thread api-8rd --frames 8 --rotate-deg-per-frame 5 --out DIR", rig_path.display());
    Ok(())
}
