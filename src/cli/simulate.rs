//! `threadgauge simulate`: argument parsing and printing of `app::simulate`.

use super::args;
use super::progress::Progress;
use crate::app::simulate::{
    self, CaptureKind, Chatter, ConnectionErrors, Dent, LaserMode, LocalHeight, LocalLead, Ovality,
    PeriodicLead, PipeSize, ScanRange, ScanRequest, SimulateOptions, SimulateReport, StageErrors,
    TaperChange, TargetKind, TornCrest, HOME_PRISM_Z_MM,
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

/// Stage error presets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum StageArg {
    /// A perfect stage.
    None,
    /// The reference scan stage of issue 11's targets.
    Reference,
}

fn numbers(s: &str, min: usize, max: usize, what: &str) -> Result<Vec<f64>, String> {
    let v: Vec<f64> = s
        .split(':')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("`{s}`: expected {what} (numbers separated by `:`)"))?;
    if v.len() < min || v.len() > max || v.iter().any(|x| !x.is_finite()) {
        return Err(format!("`{s}`: expected {what}"));
    }
    Ok(v)
}

fn parse_scan(s: &str) -> Result<ScanRange, String> {
    if s == "full" {
        return Ok(ScanRange::Full);
    }
    let v = numbers(s, 3, 3, "FROM:TO:STEP in mm of stage travel, or `full`")?;
    if v[2] <= 0.0 {
        return Err(format!("`{s}`: the step must be positive"));
    }
    Ok(ScanRange::Travel {
        from_mm: v[0],
        to_mm: v[1],
        step_mm: v[2],
    })
}

fn parse_periodic_lead(s: &str) -> Result<PeriodicLead, String> {
    let v = numbers(s, 2, 2, "AMPLITUDE_MM:WAVELENGTH_MM")?;
    Ok(PeriodicLead {
        amplitude_mm: v[0],
        wavelength_mm: v[1],
    })
}

fn parse_local_lead(s: &str) -> Result<LocalLead, String> {
    let v = numbers(s, 2, 2, "FROM_MM:MM_PER_IN")?;
    Ok(LocalLead {
        from_mm: v[0],
        error_mm_per_in: v[1],
    })
}

fn parse_taper_change(s: &str) -> Result<TaperChange, String> {
    let v = numbers(s, 2, 2, "AT_MM:DELTA_MM_PER_M")?;
    Ok(TaperChange {
        at_mm: v[0],
        delta_mm_per_m: v[1],
    })
}

fn parse_local_height(s: &str) -> Result<LocalHeight, String> {
    let v = numbers(s, 3, 3, "FROM_MM:TO_MM:DELTA_MM")?;
    Ok(LocalHeight {
        from_mm: v[0],
        to_mm: v[1],
        delta_mm: v[2],
    })
}

fn parse_dent(s: &str) -> Result<Dent, String> {
    let v = numbers(s, 3, 4, "Z_MM:AZIMUTH_DEG:DEPTH_MM[:RADIUS_MM]")?;
    Ok(Dent {
        axial_mm: v[0],
        azimuth_deg: v[1],
        depth_mm: v[2],
        radius_mm: v.get(3).copied().unwrap_or(1.0),
    })
}

fn parse_torn(s: &str) -> Result<TornCrest, String> {
    let v = numbers(s, 3, 4, "Z_MM:AZIMUTH_DEG:DEPTH_MM[:RADIUS_MM]")?;
    Ok(TornCrest {
        axial_mm: v[0],
        azimuth_deg: v[1],
        depth_mm: v[2],
        radius_mm: v.get(3).copied().unwrap_or(1.0),
    })
}

fn parse_chatter(s: &str) -> Result<Chatter, String> {
    let v = numbers(s, 2, 3, "AMPLITUDE_MM:WAVELENGTH_MM[:LOBES_PER_TURN]")?;
    let lobes = v.get(2).copied().unwrap_or(0.0);
    if !(lobes >= 0.0 && lobes.fract() == 0.0 && lobes <= 1000.0) {
        return Err(format!(
            "`{s}`: lobes per turn must be a whole number 0 to 1000"
        ));
    }
    Ok(Chatter {
        amplitude_mm: v[0],
        wavelength_mm: v[1],
        lobes: lobes as u32,
    })
}

fn parse_ovality(s: &str) -> Result<Ovality, String> {
    let v = numbers(s, 1, 2, "DIAMETER_DIFFERENCE_MM[:MAJOR_AZIMUTH_DEG]")?;
    Ok(Ovality {
        ovality_mm: v[0],
        major_azimuth_deg: v.get(1).copied().unwrap_or(0.0),
    })
}

/// Arguments of `simulate` for a scan of a whole box.
#[derive(Debug, Args)]
pub struct ScanArgs {
    /// Scan a whole box: FROM:TO:STEP (mm of stage travel) or `full` (the whole threaded
    /// length, the largest step that keeps one whole tooth in common per face: two pitches).
    #[arg(long, value_name = "FROM:TO:STEP|full", value_parser = parse_scan, allow_hyphen_values = true, conflicts_with_all = ["target", "ring", "frames"])]
    pub scan: Option<ScanRange>,
    /// Frames at each scan position (turned --rotate-deg-per-frame between them).
    #[arg(long, default_value_t = 1, requires = "scan")]
    pub frames_per_position: u32,
    /// Pipe z of the prism base plane at stage travel 0 (home), mm from the box face.
    #[arg(long, default_value_t = HOME_PRISM_Z_MM, allow_hyphen_values = true, value_parser = args::finite_f64, requires = "scan")]
    pub home_mm: f64,
    /// The stage's errors: `none` (a perfect stage) or `reference` (30 um backlash, 10 um step
    /// error, 20 um run-out, 0.01 deg wobble); the flags below override single terms.
    #[arg(long, value_enum, default_value_t = StageArg::None, requires = "scan")]
    pub stage_errors: StageArg,
    /// Stage backlash, micrometres.
    #[arg(long, allow_hyphen_values = true, value_parser = args::finite_f64, requires = "scan")]
    pub backlash_um: Option<f64>,
    /// Stage step error (1-sigma per position), micrometres.
    #[arg(long, allow_hyphen_values = true, value_parser = args::finite_f64, requires = "scan")]
    pub step_error_um: Option<f64>,
    /// Stage straightness: radial run-out amplitude, micrometres.
    #[arg(long, allow_hyphen_values = true, value_parser = args::finite_f64, requires = "scan")]
    pub runout_um: Option<f64>,
    /// Stage straightness: tilt wobble amplitude, degrees.
    #[arg(long, allow_hyphen_values = true, value_parser = args::finite_f64, requires = "scan")]
    pub wobble_deg: Option<f64>,
    /// Lead drift: cumulative lead error over the full-crest threads, mm.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true, value_parser = args::finite_f64)]
    pub lead_drift_mm: f64,
    /// A periodic lead error AMPLITUDE_MM:WAVELENGTH_MM.
    #[arg(long, value_name = "AMP_MM:WAVELENGTH_MM", allow_hyphen_values = true, value_parser = parse_periodic_lead)]
    pub periodic_lead: Option<PeriodicLead>,
    /// A lead error in one inch only FROM_MM:MM_PER_IN (the inch starting at FROM_MM).
    #[arg(long, value_name = "FROM_MM:MM_PER_IN", allow_hyphen_values = true, value_parser = parse_local_lead)]
    pub local_lead: Option<LocalLead>,
    /// A taper change AT_MM:DELTA_MM_PER_M (beyond AT_MM the taper is DELTA larger).
    #[arg(long, value_name = "AT_MM:DELTA_MM_PER_M", allow_hyphen_values = true, value_parser = parse_taper_change)]
    pub taper_change: Option<TaperChange>,
    /// A height error over part of the length FROM_MM:TO_MM:DELTA_MM.
    #[arg(long, value_name = "FROM_MM:TO_MM:DELTA_MM", allow_hyphen_values = true, value_parser = parse_local_height)]
    pub local_height: Option<LocalHeight>,
    /// A dent Z_MM:AZIMUTH_DEG:DEPTH_MM[:RADIUS_MM] (radius 1 mm by default); repeatable.
    #[arg(long, value_name = "Z:AZ:DEPTH[:R]", allow_hyphen_values = true, value_parser = parse_dent)]
    pub dent: Vec<Dent>,
    /// A torn crest Z_MM:AZIMUTH_DEG:DEPTH_MM[:RADIUS_MM] (radius 1 mm by default); repeatable.
    #[arg(long, value_name = "Z:AZ:DEPTH[:R]", allow_hyphen_values = true, value_parser = parse_torn)]
    pub torn_crest: Vec<TornCrest>,
    /// Chatter AMPLITUDE_MM:WAVELENGTH_MM[:LOBES_PER_TURN].
    #[arg(long, value_name = "AMP_MM:WAVELENGTH_MM[:LOBES]", value_parser = parse_chatter)]
    pub chatter: Option<Chatter>,
    /// Ovality DIAMETER_DIFFERENCE_MM[:MAJOR_AZIMUTH_DEG].
    #[arg(long, value_name = "MM[:AZ]", allow_hyphen_values = true, value_parser = parse_ovality)]
    pub ovality: Option<Ovality>,
    /// Azimuth along which the truth's connection figures are computed, degrees.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true, value_parser = args::finite_f64, requires = "scan")]
    pub truth_azimuth_deg: f64,
    /// Render at this fraction of the camera's resolution (binned pixels, same optics), 0.1-1.
    #[arg(long, default_value_t = 1.0, value_parser = args::finite_f64)]
    pub pixel_scale: f64,
}

impl ScanArgs {
    /// The stage errors of the preset and the single-term flags (seeded with --seed).
    fn stage(&self, seed: u64) -> StageErrors {
        let mut e = match self.stage_errors {
            StageArg::None => StageErrors {
                seed,
                ..StageErrors::default()
            },
            StageArg::Reference => StageErrors::reference(seed),
        };
        if let Some(b) = self.backlash_um {
            e.backlash_mm = b * 1e-3;
        }
        if let Some(s) = self.step_error_um {
            e.step_error_mm = s * 1e-3;
        }
        if let Some(r) = self.runout_um {
            e.runout_mm = r * 1e-3;
        }
        if let Some(w) = self.wobble_deg {
            e.wobble_deg = w;
        }
        e
    }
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
    /// Scan flags and errors along the length of a box.
    #[command(flatten)]
    pub box_scan: Box<ScanArgs>,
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
            scan: self.box_scan.scan.map(|range| ScanRequest {
                range,
                frames_per_position: self.box_scan.frames_per_position,
                stage: self.box_scan.stage(self.seed),
                home_mm: self.box_scan.home_mm,
                geometry: None,
                truth_azimuth_deg: self.box_scan.truth_azimuth_deg,
            }),
            connection_errors: ConnectionErrors {
                lead_drift_mm: self.box_scan.lead_drift_mm,
                periodic_lead: self.box_scan.periodic_lead,
                local_lead: self.box_scan.local_lead,
                taper_change: self.box_scan.taper_change,
                local_height: self.box_scan.local_height,
                dents: self.box_scan.dent.clone(),
                torn_crests: self.box_scan.torn_crest.clone(),
                chatter: self.box_scan.chatter,
                ovality: self.box_scan.ovality,
            },
            pixel_scale: self.box_scan.pixel_scale,
            out: self.out.clone(),
        }
    }
}

/// Runs `simulate`.
pub fn run(args: SimulateArgs) -> anyhow::Result<()> {
    let opts = args.to_options();
    let bar = if opts.scan.is_some() {
        Progress::spinner("rendering the scan's frames", args.json)
    } else {
        Progress::bar(opts.frames, "frames rendered", args.json)
    };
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
        CaptureKind::Thread if r.scan.is_some() => {
            let s = r.scan.as_ref().map(|s| {
                format!(
                    "{} positions {:.3}..{:.3} mm every {:.3} mm ({:.2} mm overlap per face), {} frame(s) each",
                    s.positions, s.travel_mm[0], s.travel_mm[1], s.step_mm, s.overlap_mm, s.frames_per_position
                )
            });
            format!(
                "wrote a scan of {}: {} frames, {} to {} in {:.1} s",
                r.what,
                r.frames,
                s.unwrap_or_default(),
                r.out,
                r.render_s
            )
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
