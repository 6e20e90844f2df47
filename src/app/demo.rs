//! The demo: render one frame of the reference rig with the digital twin into a fresh
//! directory and measure it, as `threadgauge replay` would.

use crate::app::error::{AppError, Context};
use crate::app::measure::FrameReport;
use crate::app::output::{format_version, Elements};
use crate::app::simulate::{build_simulator, SimulateOptions};
use crate::base::rig::REFERENCE_RIG_TOML;
use crate::sim::{write_capture, LaserMode};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::Instant;

/// Options of the demo.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DemoOptions {
    /// Where to write the capture (default: a new directory under the system temp dir).
    pub out: Option<PathBuf>,
    /// Seed of noise and speckle.
    pub seed: u64,
    /// Replace the demo's files (reference-rig.toml, capture/) where `out` already holds them.
    pub force: bool,
}

/// The files the demo writes in its directory.
const DEMO_FILES: [&str; 2] = ["reference-rig.toml", "capture"];

/// The result of the demo.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoReport {
    /// [`crate::app::output::OUTPUT_FORMAT_VERSION`].
    #[serde(default = "format_version")]
    pub format_version: u32,
    /// The directory written.
    pub out: String,
    /// The reference rig file written.
    pub rig_file: String,
    /// The capture directory (manifest.json, frames.jsonl, frames/, truth.jsonl, calib.json).
    pub capture: String,
    /// The rendered frame.
    pub frame_file: String,
    /// Wall-clock time of the rendering, seconds.
    pub render_s: f64,
    /// The true values of the rendered thread.
    pub truth: Elements,
    /// The frame measured with the pipeline.
    pub measured: FrameReport,
    /// Measured minus true values (null when the frame was not measured).
    pub error: Option<Elements>,
}

/// A fresh directory name under the system temp dir.
fn fresh_dir() -> PathBuf {
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis())
        .unwrap_or(0);
    std::env::temp_dir().join(format!("threadgauge-demo-{}-{stamp}", std::process::id()))
}

/// Runs the demo: writes the reference rig and a one-frame API 10-round 2-7/8 in capture, then
/// measures the frame.
pub fn run(opts: &DemoOptions) -> Result<DemoReport, AppError> {
    let out = opts.out.clone().unwrap_or_else(fresh_dir);
    // An earlier demo's (or anyone's) files there are kept unless --force; with it, the demo's
    // own two entries are removed and written again, nothing else.
    for name in DEMO_FILES {
        let p = out.join(name);
        let Ok(meta) = std::fs::symlink_metadata(&p) else {
            continue;
        };
        if !opts.force {
            return Err(AppError::Invalid(format!(
                "--out {}: {} exists: refusing to overwrite it (pass --force to replace the \
                 demo's files, or choose another --out)",
                out.display(),
                p.display()
            )));
        }
        let removed = if meta.is_dir() {
            std::fs::remove_dir_all(&p)
        } else {
            std::fs::remove_file(&p)
        };
        removed.map_err(|source| AppError::Io {
            context: format!("removing {} (--force)", p.display()),
            source,
        })?;
    }
    std::fs::create_dir_all(&out).map_err(|source| AppError::Io {
        context: format!("creating {}", out.display()),
        source,
    })?;
    let rig_path = out.join("reference-rig.toml");
    crate::base::write_atomic(&rig_path, REFERENCE_RIG_TOML.as_bytes()).map_err(|source| {
        AppError::Io {
            context: format!("writing {}", rig_path.display()),
            source,
        }
    })?;
    let capture = out.join("capture");
    let sim_opts = SimulateOptions {
        seed: opts.seed,
        ..SimulateOptions::new(rig_path.clone(), capture.clone())
    };
    let t0 = Instant::now();
    let sim = build_simulator(&sim_opts)?;
    write_capture(&sim, &capture, 1, LaserMode::On, |_| {})
        .context_with(|| format!("writing capture {}", capture.display()))?;
    let render_s = t0.elapsed().as_secs_f64();
    let t = sim.thread();
    let truth = Elements {
        pitch_mm: t.pitch_mm(),
        thread_height_mm: t.thread_height_mm(),
        taper_mm_per_m: t.taper_mm_per_m(),
    };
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
        .ok_or_else(|| AppError::Invalid("the demo capture holds no frame".into()))?;
    let t1 = Instant::now();
    let img = cap.read_frame(rec)?;
    let decode_us = t1.elapsed().as_secs_f64() * 1e6;
    let res = pipe.measure_frame(&img)?;
    let measured = FrameReport::new(rec.seq, &res, decode_us);
    Ok(DemoReport {
        format_version: format_version(),
        out: out.display().to_string(),
        rig_file: rig_path.display().to_string(),
        capture: capture.display().to_string(),
        frame_file: cap.frame_path(rec).display().to_string(),
        render_s,
        truth,
        error: measured.elements().map(|m| m.minus(&truth)),
        measured,
    })
}
