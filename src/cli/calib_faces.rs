//! `threadgauge calib faces`: the prism faces from a setting-ring capture (calib::faces).

use anyhow::Context;
use clap::Args;
use serde_json::json;
use std::path::PathBuf;

use crate::app::ring::solve_capture;
use crate::base::Calibration;
use crate::calib::faces::FaceSolveOptions;

/// Arguments of `calib faces`.
#[derive(Debug, Args)]
pub struct FacesArgs {
    /// Capture directory of the setting ring (laser on), e.g. from `simulate --ring 70.0`.
    #[arg(long)]
    pub capture: PathBuf,
    /// Ring bore diameter, mm (optional when the capture's manifest records the ring).
    #[arg(long)]
    pub diameter: Option<f64>,
    /// Calibration to start from (its stereo pair and probe frame are kept).
    #[arg(long)]
    pub calib: PathBuf,
    /// Output calibration file with the solved faces.
    #[arg(long)]
    pub out: PathBuf,
    /// Rig file (line width, bit depth); default: the rig the capture's manifest records.
    #[arg(long)]
    pub rig: Option<PathBuf>,
    /// Design tolerance of each face tilt (prior sigma), degrees.
    #[arg(long, default_value_t = 0.5)]
    pub tilt_sigma_deg: f64,
    /// Design tolerance of each face position along its normal (prior sigma), mm.
    #[arg(long, default_value_t = 0.2)]
    pub offset_sigma_mm: f64,
    /// Replace an existing output file.
    #[arg(long)]
    pub force: bool,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs `calib faces`.
pub fn run(a: FacesArgs) -> anyhow::Result<()> {
    if a.out.exists() && !a.force {
        anyhow::bail!(
            "calibration file {} exists: refusing to overwrite it (pass --force to replace it)",
            a.out.display()
        );
    }
    let start = Calibration::load(&a.calib)?;
    let rig = match &a.rig {
        Some(p) => Some(crate::optics::load_rig(p)?),
        None => None,
    };
    let opts = FaceSolveOptions {
        tilt_sigma_deg: a.tilt_sigma_deg,
        offset_sigma_mm: a.offset_sigma_mm,
        ..FaceSolveOptions::default()
    };
    let command = format!(
        "threadgauge calib faces --capture {} --calib {} --out {}{}",
        a.capture.display(),
        a.calib.display(),
        a.out.display(),
        a.diameter
            .map(|d| format!(" --diameter {d}"))
            .unwrap_or_default()
    );
    let out = solve_capture(
        &a.capture,
        &start,
        a.diameter,
        rig.as_ref(),
        &opts,
        &command,
    )
    .with_context(|| format!("solving prism faces from {}", a.capture.display()))?;
    out.calibration.save(&a.out, a.force)?;
    let s = &out.solution;
    if a.json {
        let v = json!({
            "diameter_mm": s.diameter_mm,
            "frames": s.frames,
            "points_used": s.points_used,
            "points_rejected": s.points_rejected,
            "residual_rms_mm": s.residual_rms_mm,
            "start_residual_rms_mm": s.start_residual_rms_mm,
            "unobservable_directions": s.unobservable_directions,
            "prior_dominated_directions": s.prior_dominated_directions,
            "faces": s.faces,
            "rings": s.rings,
            "out": a.out.display().to_string(),
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!(
        "setting ring D={:.3} mm: {} frames, {} points ({} rejected), residual RMS {:.2} um \
         (design faces {:.2} um)",
        s.diameter_mm,
        s.frames,
        s.points_used,
        s.points_rejected,
        s.residual_rms_mm * 1e3,
        s.start_residual_rms_mm * 1e3
    );
    for (k, f) in s.faces.iter().enumerate() {
        println!(
            "face {k}: normal moved {:.4} deg, offset {:+.4} mm; sigma tilt {:.4}/{:.4} deg, \
             offset {:.4} mm (x prior: {:.2} {:.2} {:.2}); rms {:.2} um over {} points",
            f.angle_change_deg,
            f.offset_change_mm,
            f.sigma[0],
            f.sigma[1],
            f.sigma[2],
            f.sigma_over_prior[0],
            f.sigma_over_prior[1],
            f.sigma_over_prior[2],
            f.rms_mm * 1e3,
            f.points
        );
    }
    println!(
        "observability: {} of 12 face directions not determined by the ring data, {} held \
         mainly by the design prior",
        s.unobservable_directions, s.prior_dominated_directions
    );
    println!("wrote {}", a.out.display());
    Ok(())
}
