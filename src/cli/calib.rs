//! `threadgauge calib`: capture sessions, solve and verify calibrations.

use super::args;
use anyhow::bail;
use clap::{Args, Subcommand};
use std::path::PathBuf;

use crate::app::calib::{
    self as app_calib, CalibSolveReport, CameraModel, CaptureEvent, CaptureReport, CaptureRequest,
    SolveImages, SolveRequest, TargetSource, VerifyRequest,
};

/// Calibration subcommands.
#[derive(Debug, Subcommand)]
pub enum CalibCommand {
    /// Solve a camera (--images) or stereo (--left/--right, --split-halves) calibration.
    Solve(SolveArgs),
    /// Check a calibration against a dot target: dot-to-dot distances vs nominal.
    Verify(VerifyArgs),
    /// Record a calibration capture from any camera (or the twin): views kept as they add
    /// coverage, laser off.
    Capture(CaptureArgs),
    /// Solve the prism faces from a setting-ring capture (`simulate --ring`).
    Faces(super::calib_faces::FacesArgs),
}

/// Arguments of `calib capture`.
#[derive(Debug, Args)]
pub struct CaptureArgs {
    /// Camera id: genicam:<aravis id>, v4l2:<path>, replay:<dir>, or sim (the twin renders the
    /// target at varied poses).
    #[arg(long, value_parser = args::non_empty_string)]
    pub camera: String,
    /// Target TOML file.
    #[arg(long, value_parser = args::non_empty_path)]
    pub target: PathBuf,
    /// Rig file: the target is then detected in both virtual cameras' halves of every frame
    /// (and the rig is recorded). Default for `sim`: the built-in reference rig
    /// (hw/rigs/reference.toml).
    #[arg(long, value_parser = args::non_empty_path)]
    pub rig: Option<PathBuf>,
    /// Laser controller port, or `emulator`: switched off, and kept off, for the session.
    #[arg(long, value_parser = args::non_empty_string)]
    pub laser: Option<String>,
    /// Output capture directory (must not hold a capture).
    #[arg(long, value_parser = args::non_empty_path)]
    pub out: PathBuf,
    /// Stop when this many views are kept.
    #[arg(long, default_value_t = 20, value_parser = args::count_usize, allow_negative_numbers = true)]
    pub views: usize,
    /// Stop after examining this many frames.
    #[arg(long, default_value_t = 600, value_parser = args::count, allow_negative_numbers = true)]
    pub max_frames: u64,
    /// Enable libaravis's in-process Fake camera (genicam backend).
    #[arg(long)]
    pub fake: bool,
    /// sim: tilt range of the rendered poses, degrees (min,max).
    #[arg(long, value_delimiter = ',', default_values_t = [0.0, 45.0], value_parser = args::angle_deg, allow_hyphen_values = true)]
    pub tilt_deg: Vec<f64>,
    /// sim: seed of the poses and the noise.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Print the session's report as one JSON object (docs/output-rig.md).
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `calib solve`.
#[derive(Debug, Args)]
pub struct SolveArgs {
    /// Folder of images or a capture directory (single camera, or the rig with --split-halves).
    #[arg(long, value_parser = args::non_empty_path)]
    pub images: Option<PathBuf>,
    /// Left camera's images (stereo; paired with --right by sorted order).
    #[arg(long, requires = "right", value_parser = args::non_empty_path)]
    pub left: Option<PathBuf>,
    /// Right camera's images (stereo).
    #[arg(long, requires = "left", value_parser = args::non_empty_path)]
    pub right: Option<PathBuf>,
    /// Treat each image as the rig's two virtual cameras (split from the rig file).
    #[arg(long)]
    pub split_halves: bool,
    /// With --split-halves: solve separate intrinsics for the two virtual cameras (default: one
    /// set, shared, as they are one real lens seen through flat mirrors).
    #[arg(long, requires = "split_halves")]
    pub separate_intrinsics: bool,
    /// Rig file (for --split-halves when the capture records none; also gives the prism design).
    #[arg(long, value_parser = args::non_empty_path)]
    pub rig: Option<PathBuf>,
    /// Target TOML file (calib/targets/*.toml); not needed for captures that record one.
    #[arg(long, value_parser = args::non_empty_path)]
    pub target: Option<PathBuf>,
    /// Checkerboard inner corners COLSxROWS (instead of --target).
    #[arg(long, value_parser = args::non_empty_string)]
    pub checkerboard: Option<String>,
    /// Checkerboard square size, mm (with --checkerboard).
    #[arg(long, default_value_t = 25.0, value_parser = args::positive_f64, allow_negative_numbers = true)]
    pub square: f64,
    /// Camera model: `brown-conrady` (k1 k2 p1 p2 k3, no skew) or `zhang` (skew, k1 k2).
    #[arg(long, default_value = "brown-conrady", value_parser = args::non_empty_string)]
    pub model: String,
    /// Parameters to hold fixed, comma-separated (fx, fy, cx, cy, skew, k1, k2, p1, p2, k3).
    #[arg(long, value_delimiter = ',', value_parser = args::non_empty_string)]
    pub fix: Vec<String>,
    /// Output calibration file.
    #[arg(long, value_parser = args::non_empty_path)]
    pub out: PathBuf,
    /// Replace an existing output file.
    #[arg(long)]
    pub force: bool,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `calib verify`.
#[derive(Debug, Args)]
pub struct VerifyArgs {
    /// Capture directory or folder of dot-target images (rig images, both halves).
    #[arg(long, value_parser = args::non_empty_path)]
    pub images: PathBuf,
    /// Dot target TOML (not needed for captures that record one).
    #[arg(long, value_parser = args::non_empty_path)]
    pub target: Option<PathBuf>,
    /// Calibration file to check.
    #[arg(long, value_parser = args::non_empty_path)]
    pub calib: PathBuf,
    /// Histogram of the distance errors (PNG); default: verify-histogram.png beside --calib.
    /// An existing file is kept unless --force.
    #[arg(long, value_parser = args::non_empty_path)]
    pub plot: Option<PathBuf>,
    /// Replace an existing histogram file.
    #[arg(long)]
    pub force: bool,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs a `calib` subcommand.
pub fn run(cmd: CalibCommand) -> anyhow::Result<()> {
    match cmd {
        CalibCommand::Solve(a) => run_solve(a),
        CalibCommand::Verify(a) => run_verify(a),
        CalibCommand::Capture(a) => run_capture(a),
        CalibCommand::Faces(a) => super::calib_faces::run(a),
    }
}

fn command_line() -> String {
    std::env::args().collect::<Vec<_>>().join(" ")
}

fn solve_request(a: &SolveArgs) -> anyhow::Result<SolveRequest> {
    let images = match (&a.left, &a.right, &a.images) {
        (Some(l), Some(r), _) => SolveImages::Pair {
            left: l.clone(),
            right: r.clone(),
        },
        (_, _, Some(dir)) => SolveImages::One(dir.clone()),
        _ => bail!("no images: pass --images DIR, or --left DIR --right DIR"),
    };
    let target = match (&a.target, &a.checkerboard) {
        (Some(f), _) => TargetSource::File(f.clone()),
        (None, Some(p)) => TargetSource::Checkerboard {
            pattern: p.clone(),
            square_mm: a.square,
        },
        (None, None) => TargetSource::Recorded,
    };
    Ok(SolveRequest {
        images,
        split_halves: a.split_halves,
        separate_intrinsics: a.separate_intrinsics,
        rig: a.rig.clone(),
        target,
        model: CameraModel::parse(&a.model)?,
        fix: a.fix.clone(),
        out: a.out.clone(),
        force: a.force,
        command: command_line(),
    })
}

fn run_solve(a: SolveArgs) -> anyhow::Result<()> {
    let rep = app_calib::solve(&solve_request(&a)?)?;
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&rep)?);
        return Ok(());
    }
    match &rep {
        CalibSolveReport::Camera(c) => {
            outln!(
                "camera calibration from {} of {} images ({:?})",
                c.images_used,
                c.images_total,
                c.target
            );
            outln!(
                "  fx {:.3} fy {:.3} cx {:.3} cy {:.3} skew {:.4}",
                c.fx,
                c.fy,
                c.cx,
                c.cy,
                c.skew
            );
            outln!("  dist [k1 k2 p1 p2 k3] {:?}", c.dist);
            outln!("  std  {:?}", c.std_devs_in_order());
            outln!(
                "  rms {:.4} px; outlier images: {:?}",
                c.rms_px,
                c.outlier_images
            );
            for r in &c.rejected {
                outln!("  rejected {}: {}", r.image, r.reason);
            }
            outln!("wrote {}", c.out.display());
        }
        CalibSolveReport::Stereo(st) => {
            outln!("stereo calibration from {} views", st.images_used);
            for (n, k) in [("left ", st.left), ("right", st.right)] {
                outln!(
                    "  {n} fx {:.3} fy {:.3} cx {:.3} cy {:.3} dist {:?}",
                    k.fx,
                    k.fy,
                    k.cx,
                    k.cy,
                    k.dist
                );
            }
            outln!(
                "  R (rotation vector, rad) {:?}  T (mm) {:?}",
                st.rotation_vector,
                st.translation
            );
            outln!(
                "  baseline {:.4} mm; rms {:.4} px; outlier views: {:?}",
                st.baseline,
                st.rms_px,
                st.outlier_images
            );
            for r in &st.rejected {
                outln!("  rejected {}: {}", r.image, r.reason);
            }
            outln!("wrote {}", st.out.display());
        }
    }
    Ok(())
}

fn run_verify(a: VerifyArgs) -> anyhow::Result<()> {
    let rep = app_calib::verify(&VerifyRequest {
        images: a.images.clone(),
        target: a.target.clone(),
        calib: a.calib.clone(),
        plot: a.plot.clone(),
        force: a.force,
    })?;
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&rep)?);
    } else {
        outln!(
            "dot-target check of {} on {} images: {} distances",
            rep.calib.display(),
            rep.images_used.len(),
            rep.distances
        );
        outln!(
            "  max {:.2} um, mean {:.2} um, rms {:.2} um",
            rep.max_error_um,
            rep.mean_error_um,
            rep.rms_error_um
        );
        outln!("  histogram: {}", rep.histogram.display());
    }
    Ok(())
}

fn run_capture(a: CaptureArgs) -> anyhow::Result<()> {
    let [t_lo, t_hi] = a.tilt_deg[..] else {
        bail!(
            "--tilt-deg: expected MIN,MAX in degrees, got {:?}",
            a.tilt_deg
        );
    };
    let req = CaptureRequest {
        camera: a.camera.clone(),
        target: a.target.clone(),
        rig: a.rig.clone(),
        laser: a.laser.clone(),
        out: a.out.clone(),
        views: a.views,
        max_frames: a.max_frames,
        fake: a.fake,
        tilt_deg: [t_lo, t_hi],
        seed: a.seed,
    };
    let stop = super::devices::stop_flag();
    // On a terminal the coverage summary is redrawn in place; otherwise (and with --json) one
    // block of plain lines per frame goes to stderr.
    let bar = super::devices::live_bar(a.json, Some(a.max_frames));
    let live = !bar.is_hidden();
    let rep = app_calib::capture(&req, &stop, &mut |ev| {
        match ev {
        CaptureEvent::Frame {
            frame,
            verdict,
            coverage,
            ..
        } => {
            let status = format!("frame {frame}: {}", verdict.text());
            bar.set_position(frame);
            if live {
                bar.set_message(format!("{status}\n{}", coverage.join("\n")));
            } else if !a.json {
                eprintln!("{status}");
                for l in &coverage {
                    eprintln!("{l}");
                }
            }
        }
        CaptureEvent::Enough { views } => bar.suspend(|| {
            eprintln!(
                "enough views collected for a calibration ({views} views); continuing to --views {}",
                a.views
            )
        }),
        CaptureEvent::Note(m) => bar.suspend(|| tracing::info!("{m}")),
    }
    });
    bar.finish_and_clear();
    let rep = rep?;
    print_capture(&rep, a.json, live)
}

fn print_capture(rep: &CaptureReport, json: bool, live: bool) -> anyhow::Result<()> {
    if json {
        outln!("{}", serde_json::to_string(rep)?);
        return Ok(());
    }
    if live {
        // The live summary is cleared at the end: its last state stays on the screen.
        for l in &rep.coverage {
            eprintln!("{l}");
        }
    }
    outln!(
        "{}: target found in {} of {} frames, {} views kept in {}{}",
        rep.ended_by,
        rep.target_found,
        rep.frames,
        rep.views_kept,
        rep.out.display(),
        if rep.enough {
            " (enough for a calibration)"
        } else {
            " (NOT enough for a good calibration: see the coverage above)"
        }
    );
    Ok(())
}
