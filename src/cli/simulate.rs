//! `threadgauge simulate`: argument parsing and printing of `app::simulate`.

use super::args;
use super::progress::Progress;
use crate::app::simulate::{
    self, CaptureKind, LaserMode, PipeSize, SimulateOptions, SimulateReport, TargetKind,
};
use clap::{Args, ValueEnum};
use std::path::PathBuf;

/// Laser state of the rendered frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum LaserArg {
    /// Laser on in every frame.
    On,
    /// Laser off (ambient light only).
    Off,
    /// On in even frames, off in odd frames.
    Alternate,
}

/// Calibration target to render instead of the thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum TargetArg {
    /// A checkerboard.
    Checkerboard,
    /// A dot grid.
    Dots,
}

/// Pipe size the probe is in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PipeArg {
    /// 2-7/8 in tubing box (about 70 mm bore).
    #[value(name = "2-7/8")]
    P278,
    /// 3-1/2 in tubing box (about 86 mm bore).
    #[value(name = "3-1/2")]
    P312,
}

/// Arguments of `simulate`.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Rig file (hw/rigs/*.toml).
    #[arg(long, value_parser = args::non_empty_path)]
    pub rig: PathBuf,
    /// Thread form: api-10rd, api-8rd or buttress.
    #[arg(long, default_value = "api-10rd", value_parser = args::non_empty_string)]
    pub thread: String,
    /// Number of frames.
    #[arg(long, default_value_t = 1)]
    pub frames: u64,
    /// Seed of noise and speckle (rendering is deterministic per seed).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Read noise, 1-sigma, DN of the output depth.
    #[arg(long, default_value_t = 2.0, allow_hyphen_values = true, value_parser = args::finite_f64)]
    pub noise: f64,
    /// Radial offset of the probe axis from the pipe axis, mm (overrides the rig's placement).
    #[arg(long, allow_hyphen_values = true, value_parser = args::finite_f64)]
    pub offset_mm: Option<f64>,
    /// Tilt of the probe axis against the pipe axis, degrees (overrides the rig's placement).
    #[arg(long, allow_hyphen_values = true, value_parser = args::finite_f64)]
    pub tilt_deg: Option<f64>,
    /// Deliberate lead error, mm per inch.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true, value_parser = args::lead_error_mm_per_in)]
    pub lead_error_mm_per_in: f64,
    /// Deliberate taper error on diameter, mm/m.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true, value_parser = args::taper_error_mm_per_m)]
    pub taper_error_mm_per_m: f64,
    /// Deliberate thread height error, mm (within ±1 mm; the form may allow less).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true, value_parser = args::height_error_mm)]
    pub height_error_mm: f64,
    /// A dent of this depth (mm, towards the axis, at most 5), 1 mm radius, in the middle of
    /// face 0's view.
    #[arg(long, value_parser = args::dent_mm, allow_negative_numbers = true)]
    pub dent_mm: Option<f64>,
    /// Probe rotation about its axis between frames, degrees (within ±360).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true, value_parser = args::angle_deg)]
    pub rotate_deg_per_frame: f64,
    /// Laser state: on, off or alternate.
    #[arg(long, value_enum, default_value_t = LaserArg::On)]
    pub laser: LaserArg,
    /// Pipe size.
    #[arg(long, value_enum, default_value_t = PipeArg::P278)]
    pub pipe: PipeArg,
    /// Render calibration target images instead (laser off).
    #[arg(long, value_enum)]
    pub target: Option<TargetArg>,
    /// Render a plain setting ring of this bore diameter (mm) instead of the thread, for
    /// `calib faces`; --offset-mm, --tilt-deg and --rotate-deg-per-frame place the probe in it.
    #[arg(long, value_name = "DIAMETER_MM", conflicts_with = "target", value_parser = args::positive_f64, allow_negative_numbers = true)]
    pub ring: Option<f64>,
    /// Output capture directory (must not hold a capture yet).
    #[arg(long, value_parser = args::non_empty_path)]
    pub out: PathBuf,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
}

impl SimulateArgs {
    /// The app layer's options of these arguments.
    pub fn to_options(&self) -> SimulateOptions {
        SimulateOptions {
            rig: self.rig.clone(),
            thread: self.thread.clone(),
            frames: self.frames,
            seed: self.seed,
            noise: self.noise,
            offset_mm: self.offset_mm,
            tilt_deg: self.tilt_deg,
            lead_error_mm_per_in: self.lead_error_mm_per_in,
            taper_error_mm_per_m: self.taper_error_mm_per_m,
            height_error_mm: self.height_error_mm,
            dent_mm: self.dent_mm,
            rotate_deg_per_frame: self.rotate_deg_per_frame,
            laser: match self.laser {
                LaserArg::On => LaserMode::On,
                LaserArg::Off => LaserMode::Off,
                LaserArg::Alternate => LaserMode::Alternate,
            },
            pipe: match self.pipe {
                PipeArg::P278 => PipeSize::Tubing2_7_8,
                PipeArg::P312 => PipeSize::Tubing3_1_2,
            },
            target: self.target.map(|t| match t {
                TargetArg::Checkerboard => TargetKind::Checkerboard,
                TargetArg::Dots => TargetKind::Dots,
            }),
            ring: self.ring,
            out: self.out.clone(),
        }
    }
}

/// Runs `simulate`.
pub fn run(args: SimulateArgs) -> anyhow::Result<()> {
    let opts = args.to_options();
    let bar = Progress::bar(opts.frames, "frames rendered", args.json);
    let report = simulate::simulate(&opts, |done, _| bar.set(done))?;
    bar.finish();
    if args.json {
        outln!("{}", serde_json::to_string(&report)?);
    } else {
        outln!("{}", report_text(&report));
    }
    Ok(())
}

/// The line `simulate` prints.
pub fn report_text(r: &SimulateReport) -> String {
    match r.kind {
        CaptureKind::Target => {
            format!("wrote {} target frames ({}) to {}", r.frames, r.what, r.out)
        }
        CaptureKind::Thread | CaptureKind::Ring => format!(
            "wrote {} frames of {} to {} ({})",
            r.frames,
            r.what,
            r.out,
            r.files.join(", ")
        ),
    }
}
