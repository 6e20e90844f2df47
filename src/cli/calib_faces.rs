//! `threadgauge calib faces`: argument parsing and printing of `app::faces` (the prism faces
//! from a setting-ring capture).

use super::args;
use crate::app::faces::{self, FacesOptions};
use clap::Args;
use std::path::PathBuf;

/// Arguments of `calib faces`.
#[derive(Debug, Args)]
pub struct FacesArgs {
    /// Capture directory of the setting ring (laser on), e.g. from `simulate --ring 70.0`.
    #[arg(long, value_parser = args::non_empty_path)]
    pub capture: PathBuf,
    /// Ring bore diameter, mm (optional when the capture's manifest records the ring).
    #[arg(long, value_parser = args::positive_f64, allow_negative_numbers = true)]
    pub diameter: Option<f64>,
    /// Calibration to start from (its stereo pair and probe frame are kept).
    #[arg(long, value_parser = args::non_empty_path)]
    pub calib: PathBuf,
    /// Output calibration file with the solved faces.
    #[arg(long, value_parser = args::non_empty_path)]
    pub out: PathBuf,
    /// Rig file (line width, bit depth); default: the rig the capture's manifest records.
    #[arg(long, value_parser = args::non_empty_path)]
    pub rig: Option<PathBuf>,
    /// Design tolerance of each face tilt (prior sigma), degrees.
    #[arg(long, default_value_t = 0.5, value_parser = args::positive_f64, allow_negative_numbers = true)]
    pub tilt_sigma_deg: f64,
    /// Design tolerance of each face position along its normal (prior sigma), mm.
    #[arg(long, default_value_t = 0.2, value_parser = args::positive_f64, allow_negative_numbers = true)]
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
    let s = faces::solve(&FacesOptions {
        capture: a.capture.clone(),
        diameter: a.diameter,
        calib: a.calib.clone(),
        out: a.out.clone(),
        rig: a.rig.clone(),
        tilt_sigma_deg: a.tilt_sigma_deg,
        offset_sigma_mm: a.offset_sigma_mm,
        force: a.force,
    })?;
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&s)?);
        return Ok(());
    }
    outln!(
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
        outln!(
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
    outln!(
        "observability: {} of 12 face directions not determined by the ring data, {} held \
         mainly by the design prior",
        s.unobservable_directions,
        s.prior_dominated_directions
    );
    outln!("wrote {}", s.out);
    Ok(())
}
