//! `threadgauge design`: argument parsing and printing of `app::design` (imaging parameters of
//! a rig, optimisation and sensitivity sweeps).

use super::args;
use crate::app::design::{
    self, DesignOptions, DesignReport, OptimizeOptions, SweepOptions, SweepReport, AGREE_REL,
};
use anyhow::Context;
use clap::{Args, Subcommand};
use std::path::PathBuf;

/// Arguments of `design`.
#[derive(Debug, Args)]
pub struct DesignArgs {
    /// `optimize` or `sweep`; without one, prints the rig's imaging parameters.
    #[command(subcommand)]
    pub action: Option<DesignAction>,
    #[command(flatten)]
    pub common: CommonArgs,
    /// Override a structural parameter by its paper symbol: alpha beta d L Sx Sy f l h gamma
    /// theta delta R (degrees, mm), e.g. `--set beta=52`.
    #[arg(long = "set", value_name = "NAME=VALUE")]
    pub set: Vec<String>,
    /// Print JSON (closed form, ray traced and their difference for each parameter; the
    /// sweep table; the optimisation's result).
    #[arg(long, global = true)]
    pub json: bool,
}

/// Options shared by every `design` form.
#[derive(Debug, Args)]
pub struct CommonArgs {
    /// Rig file (hw/rigs/*.toml).
    #[arg(long, global = true, value_parser = args::non_empty_path)]
    pub rig: Option<PathBuf>,
    /// Thread radius R at the prism apex plane for Eq. 12, mm (2-7/8 in box: about 35).
    #[arg(long, global = true, default_value_t = 35.0, value_parser = args::positive_f64, allow_negative_numbers = true)]
    pub thread_radius_mm: f64,
    /// Thread cone angle delta (full angle) for Eq. 12, degrees (default: API 62.5 mm/m).
    #[arg(long, global = true, value_parser = args::angle_deg, allow_hyphen_values = true)]
    pub delta_deg: Option<f64>,
}

/// `design` subcommands.
#[derive(Debug, Subcommand)]
pub enum DesignAction {
    /// Find structural parameters with Levenberg-Marquardt under the paper's constraints.
    Optimize(OptimizeArgs),
    /// Print the sensitivity table (Fig. 5/6, Table 1) of every imaging parameter as CSV.
    Sweep(SweepArgs),
}

/// Arguments of `design optimize`.
#[derive(Debug, Args)]
pub struct OptimizeArgs {
    /// The two pipes, smaller first: `2-7/8,3-1/2` (API box sizes) or bore diameters in mm.
    #[arg(long, default_value = "2-7/8,3-1/2", value_parser = args::non_empty_string)]
    pub pipe: String,
    /// Free structural parameters (paper symbols), comma separated.
    #[arg(long, default_value = "alpha,beta,d,L", value_parser = args::non_empty_string)]
    pub free: String,
    /// Teeth of 10 TPI to see on each face in the smaller pipe.
    #[arg(long, default_value_t = 4.0, value_parser = args::positive_f64, allow_negative_numbers = true)]
    pub teeth: f64,
    /// Output rig file.
    #[arg(long, value_parser = args::non_empty_path)]
    pub out: PathBuf,
    /// Replace an existing output file.
    #[arg(long)]
    pub force: bool,
}

/// Arguments of `design sweep`.
#[derive(Debug, Args)]
pub struct SweepArgs {
    /// Structural parameter to sweep (paper symbol).
    #[arg(long, value_parser = args::non_empty_string)]
    pub param: String,
    /// First value.
    #[arg(long, value_parser = args::finite_f64, allow_hyphen_values = true)]
    pub from: f64,
    /// Last value.
    #[arg(long, value_parser = args::finite_f64, allow_hyphen_values = true)]
    pub to: f64,
    /// Number of intervals (1 to 10000).
    #[arg(long, default_value_t = 12, value_parser = args::steps, allow_negative_numbers = true)]
    pub steps: u32,
}

fn design_options(common: &CommonArgs, set: &[String]) -> anyhow::Result<DesignOptions> {
    let mut pairs = Vec::with_capacity(set.len());
    for s in set {
        let (k, v) = s
            .split_once('=')
            .with_context(|| format!("--set {s}: expected NAME=VALUE"))?;
        let v = args::finite_f64(v).map_err(|e| anyhow::anyhow!("--set {s}: {e}"))?;
        pairs.push((k.trim().to_string(), v));
    }
    Ok(DesignOptions {
        rig: common.rig.clone(),
        thread_radius_mm: common.thread_radius_mm,
        delta_deg: common.delta_deg,
        set: pairs,
    })
}

/// Runs `design`.
pub fn run(args: DesignArgs) -> anyhow::Result<()> {
    let opts = design_options(&args.common, &args.set)?;
    match &args.action {
        None => {
            let r = design::report(&opts)?;
            if args.json {
                outln!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                print_design(&r)?;
            }
        }
        Some(DesignAction::Sweep(s)) => {
            let sweep = SweepOptions {
                param: s.param.clone(),
                from: s.from,
                to: s.to,
                steps: s.steps,
            };
            let r = design::sweep(&opts, &sweep)?;
            if args.json {
                outln!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                print_sweep_csv(&r)?;
            }
        }
        Some(DesignAction::Optimize(o)) => {
            let oo = OptimizeOptions {
                pipe: o.pipe.clone(),
                free: o.free.clone(),
                teeth: o.teeth,
                out: o.out.clone(),
                force: o.force,
            };
            let r = design::optimize_rig(&opts, &oo)?;
            if args.json {
                outln!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                outln!("{}", r.summary);
                outln!("wrote {}", r.out);
            }
        }
    }
    Ok(())
}

fn print_design(r: &DesignReport) -> std::io::Result<()> {
    let inp = &r.inputs;
    outln!(
        "rig `{}`: alpha {} beta {} d {} L {} | Sx {:.3} Sy {:.3} f {} | l {} h {} gamma {} theta {} | R {} delta {:.3}",
        r.rig, inp.alpha_deg, inp.beta_deg, inp.d_mm, inp.l_mm, inp.sx_mm, inp.sy_mm, inp.f_mm,
        inp.base_mm, inp.h_mm, inp.gamma_deg, inp.theta_deg, inp.r_mm, inp.delta_deg
    );
    outln!(
        "{:<16} {:<34} {:>14} {:>14} {:>12}  note",
        "symbol",
        "key",
        "closed form",
        "ray traced",
        "difference"
    );
    let f = |x: Option<f64>| x.map_or("-".to_string(), |x| format!("{x:.6}"));
    for q in &r.quantities {
        outln!(
            "{:<16} {:<34} {:>14} {:>14} {:>12}  {}",
            format!("{} [{}]", q.symbol, q.unit),
            q.key,
            f(q.closed_form),
            f(q.ray_traced),
            f(q.difference),
            q.note
        );
    }
    for v in &r.face_views {
        match (v.z_mm, v.teeth_10tpi) {
            (Some([z0, z1]), Some(teeth)) => outln!(
                "face {}: lit line on a {:.1} mm bore seen by both views for z = {z0:.2}..{z1:.2} mm: {:.2} mm = {:.1} teeth of 10 TPI (rig optics with distortion, smooth bore)",
                v.face,
                v.bore_diameter_mm,
                z1 - z0,
                teeth
            ),
            _ => outln!(
                "face {}: lit line on a {:.1} mm bore is not seen by both views",
                v.face, v.bore_diameter_mm
            ),
        }
    }
    let [rx, ry, rz] = r.virtual_camera_right_center_mm;
    let [lx, ly, lz] = r.virtual_camera_left_center_mm;
    outln!(
        "virtual camera centres: O_r = ({rx:.4}, {ry:.4}, {rz:.4}) mm, O_l = ({lx:.4}, {ly:.4}, {lz:.4}) mm"
    );
    outln!(
        "{} of {} printed closed forms disagree with the ray trace (> {AGREE_REL} relative); the ray-traced value is the truth (docs/optics.md)",
        r.disagreements.len(),
        r.quantities.len()
    );
    Ok(())
}

/// The sweep as CSV: the parameter, then each key's value and rate, and a last row of the mean
/// absolute rates.
fn print_sweep_csv(r: &SweepReport) -> std::io::Result<()> {
    let mut header = vec![r.param.clone()];
    for k in &r.keys {
        header.push(k.clone());
        header.push(format!("d_{k}_per_{}", r.param));
    }
    outln!("{}", header.join(","));
    let cell = |x: &Option<f64>| x.map_or(String::new(), |x| format!("{x:.6}"));
    for row in &r.rows {
        let mut line = vec![format!("{:.6}", row.value)];
        for (v, rate) in row.quantities.iter().zip(&row.rates) {
            line.push(cell(v));
            line.push(cell(rate));
        }
        outln!("{}", line.join(","));
    }
    let mut line = vec!["mean_abs_rate".to_string()];
    for m in &r.mean_abs_rate {
        line.push(String::new());
        line.push(cell(m));
    }
    outln!("{}", line.join(","));
    Ok(())
}
