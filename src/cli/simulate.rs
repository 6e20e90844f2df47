//! `threadgauge simulate`: render captures with the digital twin.

use crate::sim::{write_capture, LaserMode, SimOptions, Simulator};
use crate::thread::spec::{Dent, InternalThread, PipeSize, ThreadErrors, ThreadForm};
use anyhow::{bail, Context};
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
    #[arg(long)]
    pub rig: PathBuf,
    /// Thread form: api-10rd, api-8rd or buttress.
    #[arg(long, default_value = "api-10rd")]
    pub thread: String,
    /// Number of frames.
    #[arg(long, default_value_t = 1)]
    pub frames: u64,
    /// Seed of noise and speckle (rendering is deterministic per seed).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Read noise, 1-sigma, DN of the output depth.
    #[arg(long, default_value_t = 2.0, allow_hyphen_values = true)]
    pub noise: f64,
    /// Radial offset of the probe axis from the pipe axis, mm (overrides the rig's placement).
    #[arg(long, allow_hyphen_values = true)]
    pub offset_mm: Option<f64>,
    /// Tilt of the probe axis against the pipe axis, degrees (overrides the rig's placement).
    #[arg(long, allow_hyphen_values = true)]
    pub tilt_deg: Option<f64>,
    /// Deliberate lead error, mm per inch.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub lead_error_mm_per_in: f64,
    /// Deliberate taper error on diameter, mm/m.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub taper_error_mm_per_m: f64,
    /// Deliberate thread height error, mm.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub height_error_mm: f64,
    /// A dent of this depth (mm, towards the axis), 1 mm radius, in the middle of face 0's view.
    #[arg(long)]
    pub dent_mm: Option<f64>,
    /// Probe rotation about its axis between frames, degrees.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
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
    #[arg(long, value_name = "DIAMETER_MM", conflicts_with = "target")]
    pub ring: Option<f64>,
    /// Output capture directory (must not hold a capture yet).
    #[arg(long)]
    pub out: PathBuf,
}

/// Builds the simulator an argument set describes (shared with `demo`).
pub fn build_simulator(args: &SimulateArgs) -> anyhow::Result<Simulator> {
    let mut rig = crate::optics::load_rig(&args.rig)?;
    if let Some(r) = args.offset_mm {
        if !(r.is_finite() && r.abs() <= 5.0) {
            bail!("--offset-mm {r}: expected a radial offset between -5 and 5 mm");
        }
        rig.placement.radial_offset_mm = r;
    }
    if let Some(t) = args.tilt_deg {
        if !(t.is_finite() && t.abs() <= 3.0) {
            bail!("--tilt-deg {t}: expected a tilt between -3 and 3 degrees");
        }
        rig.placement.tilt_deg = t;
    }
    rig.validate(&args.rig)?;
    if !(args.noise.is_finite() && args.noise >= 0.0 && args.noise <= 100.0) {
        bail!(
            "--noise {}: expected a read noise between 0 and 100 DN",
            args.noise
        );
    }
    if args.frames == 0 || args.frames > 100_000 {
        bail!("--frames {}: expected 1 to 100000 frames", args.frames);
    }
    let form = ThreadForm::parse(&args.thread).with_context(|| "--thread")?;
    let pipe = match args.pipe {
        PipeArg::P278 => PipeSize::Tubing2_7_8,
        PipeArg::P312 => PipeSize::Tubing3_1_2,
    };
    let mut errors = ThreadErrors {
        lead_error_mm_per_in: args.lead_error_mm_per_in,
        taper_error_mm_per_m: args.taper_error_mm_per_m,
        height_error_mm: args.height_error_mm,
        dent: None,
    };
    let options = SimOptions {
        seed: args.seed,
        noise_dn: args.noise,
        rotate_deg_per_frame: args.rotate_deg_per_frame,
        ..SimOptions::default()
    };
    if let Some(depth) = args.dent_mm {
        // Place the dent on face 0's lit curve, in the middle of the view (frame 0).
        let plain = InternalThread::new(form, pipe, errors)?;
        let sim = Simulator::new(&rig, plain, options)?;
        let pose = sim.pose(0);
        let pipe_from_probe = pose.pipe_from_probe();
        let sections = sim.lit_sections(&pose);
        let mid = sections
            .first()
            .and_then(|s| s.points_probe.get(s.points_probe.len() / 2).copied())
            .context("--dent-mm: face 0 shows no lit wall to place the dent on")?;
        let p = pipe_from_probe * mid;
        errors.dent = Some(Dent {
            axial_mm: p.z,
            azimuth_deg: p.y.atan2(p.x).to_degrees(),
            depth_mm: depth,
            radius_mm: 1.0,
        });
    }
    let thread = InternalThread::new(form, pipe, errors)?;
    Ok(Simulator::new(&rig, thread, options)?)
}

/// Length of a rendered setting ring's bore, mm (covers every lit wall point of the rigs here).
pub const RING_LENGTH_MM: f64 = 80.0;

/// Runs `simulate`.
pub fn run(args: SimulateArgs) -> anyhow::Result<()> {
    if let Some(t) = args.target {
        return run_target(&args, t);
    }
    let mut sim = build_simulator(&args)?;
    if let Some(d) = args.ring {
        sim = sim
            .with_ring(crate::sim::SettingRing {
                diameter_mm: d,
                length_mm: RING_LENGTH_MM,
            })
            .with_context(|| format!("--ring {d}"))?;
    }
    let laser = match args.laser {
        LaserArg::On => LaserMode::On,
        LaserArg::Off => LaserMode::Off,
        LaserArg::Alternate => LaserMode::Alternate,
    };
    let t0 = std::time::Instant::now();
    let n = args.frames;
    let manifest = write_capture(&sim, &args.out, n, laser, |seq| {
        eprintln!(
            "rendered frame {}/{} ({:.1} s)",
            seq + 1,
            n,
            t0.elapsed().as_secs_f64()
        );
    })
    .with_context(|| format!("writing capture {}", args.out.display()))?;
    let what = match args.ring {
        Some(d) => format!("a setting ring D={d} mm"),
        None => args.thread.clone(),
    };
    println!(
        "wrote {} frames of {} to {} (manifest.json, frames/, truth.json, calib.json{})",
        manifest.frames.len(),
        what,
        args.out.display(),
        if args.ring.is_some() {
            ", ring.json"
        } else {
            ""
        }
    );
    Ok(())
}

/// Renders calibration target images (laser off) with `sim::target`, one target pose per frame.
fn run_target(args: &SimulateArgs, kind: TargetArg) -> anyhow::Result<()> {
    use crate::calib::target::{Checkerboard, DotGrid, Target};
    use crate::sim::target::{
        calibration_poses, poses_with_tilt, render_target_capture, TargetRenderOptions,
    };
    let rig = crate::optics::load_rig(&args.rig)?;
    if !(args.noise.is_finite() && args.noise >= 0.0 && args.noise <= 100.0) {
        bail!(
            "--noise {}: expected a read noise between 0 and 100 DN",
            args.noise
        );
    }
    if args.frames == 0 || args.frames > 1000 {
        bail!("--frames {}: expected 1 to 1000 target frames", args.frames);
    }
    let probe = crate::optics::Probe::new(&rig);
    let n = args.frames as usize;
    let (target, poses) = match kind {
        TargetArg::Checkerboard => {
            let t = Target::Checkerboard(Checkerboard {
                cols: 9,
                rows: 13,
                square_mm: 1.8,
                accuracy_um: Some(1.0),
            });
            let poses = calibration_poses(&probe, &t, n, args.seed);
            (t, poses)
        }
        TargetArg::Dots => {
            let t = Target::Dots(DotGrid {
                cols: 7,
                rows: 9,
                pitch_mm: 2.0,
                dot_diameter_mm: 0.8,
                accuracy_um: Some(1.5),
            });
            let poses = poses_with_tilt(&probe, &t, n, args.seed, [0.0, 15.0]);
            (t, poses)
        }
    };
    let opts = TargetRenderOptions {
        noise_dn: args.noise,
        ..TargetRenderOptions::default()
    };
    let m = render_target_capture(&rig, &target, &poses, &opts, args.seed, &args.out)
        .with_context(|| format!("writing target capture {}", args.out.display()))?;
    println!(
        "wrote {} target frames ({}) to {}",
        m.frames.len(),
        target.describe(),
        args.out.display()
    );
    Ok(())
}
