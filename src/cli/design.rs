//! `threadgauge design`: imaging parameters of a rig, optimisation and sensitivity sweeps.

use anyhow::{bail, Context};
use clap::{Args, Subcommand};
use std::path::PathBuf;
use threadgauge_design::*;

/// Re-exports used by this command (the library's design module).
mod threadgauge_design {
    pub use crate::optics::design::{
        api_taper_delta_deg, evaluate, virtual_centres, DesignInput, Quantity, PARAM_NAMES,
        PRINTED_SLIPS,
    };
    pub use crate::optics::optimize::{optimize, OptimizeGoal, Pipe};
}

/// Relative tolerance under which the printed formula and the ray trace "agree".
const AGREE_REL: f64 = 1e-6;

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
    /// Print JSON (closed form, ray traced and their difference for each parameter).
    #[arg(long)]
    pub json: bool,
}

/// Options shared by every `design` form.
#[derive(Debug, Args)]
pub struct CommonArgs {
    /// Rig file (hw/rigs/*.toml).
    #[arg(long, global = true)]
    pub rig: Option<PathBuf>,
    /// Thread radius R at the prism apex plane for Eq. 12, mm (2-7/8 in box: about 35).
    #[arg(long, global = true, default_value_t = 35.0)]
    pub thread_radius_mm: f64,
    /// Thread cone angle delta (full angle) for Eq. 12, degrees (default: API 62.5 mm/m).
    #[arg(long, global = true)]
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
    #[arg(long, default_value = "2-7/8,3-1/2")]
    pub pipe: String,
    /// Free structural parameters (paper symbols), comma separated.
    #[arg(long, default_value = "alpha,beta,d,L")]
    pub free: String,
    /// Teeth of 10 TPI to see on each face in the smaller pipe.
    #[arg(long, default_value_t = 4.0)]
    pub teeth: f64,
    /// Output rig file.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace an existing output file.
    #[arg(long)]
    pub force: bool,
}

/// Arguments of `design sweep`.
#[derive(Debug, Args)]
pub struct SweepArgs {
    /// Structural parameter to sweep (paper symbol).
    #[arg(long)]
    pub param: String,
    /// First value.
    #[arg(long)]
    pub from: f64,
    /// Last value.
    #[arg(long)]
    pub to: f64,
    /// Number of intervals.
    #[arg(long, default_value_t = 12)]
    pub steps: u32,
}

fn design_input(common: &CommonArgs, set: &[String]) -> anyhow::Result<(String, DesignInput)> {
    let delta = common.delta_deg.unwrap_or_else(api_taper_delta_deg);
    let (name, mut inp) = match &common.rig {
        Some(p) => {
            let rig = crate::optics::load_rig(p)?;
            (
                rig.name.clone(),
                DesignInput::from_rig(&rig, common.thread_radius_mm, delta),
            )
        }
        None => bail!("design needs --rig FILE (for example hw/rigs/reference.toml)"),
    };
    for s in set {
        let (k, v) = s
            .split_once('=')
            .with_context(|| format!("--set {s}: expected NAME=VALUE"))?;
        let v: f64 = v
            .trim()
            .parse()
            .with_context(|| format!("--set {s}: `{v}` is not a number"))?;
        inp.set(k.trim(), v).map_err(anyhow::Error::msg)?;
    }
    Ok((name, inp))
}

/// Runs `design`.
pub fn run(args: DesignArgs) -> anyhow::Result<()> {
    match &args.action {
        None => print_design(&args),
        Some(DesignAction::Sweep(s)) => sweep(&args, s),
        Some(DesignAction::Optimize(o)) => run_optimize(&args, o),
    }
}

fn print_design(args: &DesignArgs) -> anyhow::Result<()> {
    let (name, inp) = design_input(&args.common, &args.set)?;
    let qs = evaluate(&inp);
    let [o_r, o_l] = virtual_centres(&inp);
    let disagree: Vec<&Quantity> = qs.iter().filter(|q| !q.printed_agrees(AGREE_REL)).collect();
    if args.json {
        let mut m = serde_json::Map::new();
        m.insert("rig".into(), name.into());
        m.insert("inputs".into(), serde_json::to_value(inp)?);
        for q in &qs {
            let diff = q.closed_form.zip(q.ray_traced).map(|(a, b)| a - b);
            m.insert(
                q.key.into(),
                serde_json::json!({
                    "symbol": q.symbol,
                    "unit": q.unit,
                    "closed_form": q.closed_form,
                    "corrected_closed_form": q.corrected,
                    "ray_traced": q.ray_traced,
                    "difference": diff,
                    "agrees": q.printed_agrees(AGREE_REL),
                }),
            );
        }
        m.insert(
            "virtual_camera_right_center_mm".into(),
            serde_json::json!([o_r.x, o_r.y, o_r.z]),
        );
        m.insert(
            "virtual_camera_left_center_mm".into(),
            serde_json::json!([o_l.x, o_l.y, o_l.z]),
        );
        m.insert(
            "disagreements".into(),
            serde_json::json!(disagree.iter().map(|q| q.key).collect::<Vec<_>>()),
        );
        println!("{}", serde_json::to_string_pretty(&m)?);
        return Ok(());
    }
    println!(
        "rig `{name}`: alpha {} beta {} d {} L {} | Sx {:.3} Sy {:.3} f {} | l {} h {} gamma {} theta {} | R {} delta {:.3}",
        inp.alpha_deg, inp.beta_deg, inp.d_mm, inp.l_mm, inp.sx_mm, inp.sy_mm, inp.f_mm,
        inp.base_mm, inp.h_mm, inp.gamma_deg, inp.theta_deg, inp.r_mm, inp.delta_deg
    );
    println!(
        "{:<16} {:<34} {:>14} {:>14} {:>12}  note",
        "symbol", "key", "closed form", "ray traced", "difference"
    );
    let f = |x: Option<f64>| x.map_or("-".to_string(), |x| format!("{x:.6}"));
    for q in &qs {
        let diff = q.closed_form.zip(q.ray_traced).map(|(a, b)| a - b);
        let note = if q.printed_agrees(AGREE_REL) {
            String::new()
        } else if q.ray_traced.is_none() {
            "not defined for this design (no ray-traced value)".into()
        } else {
            let slip = PRINTED_SLIPS
                .iter()
                .find(|(k, _)| {
                    *k == q.key || (k.ends_with('*') && q.key.starts_with(&k[..k.len() - 1]))
                })
                .map_or("", |(_, s)| s);
            format!("DISAGREES: printed formula slips; {slip}")
        };
        println!(
            "{:<16} {:<34} {:>14} {:>14} {:>12}  {}",
            format!("{} [{}]", q.symbol, q.unit),
            q.key,
            f(q.closed_form),
            f(q.ray_traced),
            f(diff),
            note
        );
    }
    if let Some(p) = &args.common.rig {
        let rig = crate::optics::load_rig(p)?;
        let probe = crate::optics::Probe::new(&rig);
        for k in 0..4u8 {
            match probe.visible_axial_range(k, inp.r_mm, 0.02) {
                Some([z0, z1]) => println!(
                    "face {k}: lit line on a {:.1} mm bore seen by both views for z = {z0:.2}..{z1:.2} mm: {:.2} mm = {:.1} teeth of 10 TPI (rig optics with distortion, smooth bore)",
                    2.0 * inp.r_mm,
                    z1 - z0,
                    (z1 - z0) / 2.54
                ),
                None => println!("face {k}: lit line on a {:.1} mm bore is not seen by both views", 2.0 * inp.r_mm),
            }
        }
    }
    println!(
        "virtual camera centres: O_r = ({:.4}, {:.4}, {:.4}) mm, O_l = ({:.4}, {:.4}, {:.4}) mm",
        o_r.x, o_r.y, o_r.z, o_l.x, o_l.y, o_l.z
    );
    println!(
        "{} of {} printed closed forms disagree with the ray trace (> {AGREE_REL} relative); the ray-traced value is the truth (docs/optics.md)",
        disagree.len(),
        qs.len()
    );
    Ok(())
}

fn sweep(args: &DesignArgs, s: &SweepArgs) -> anyhow::Result<()> {
    let (_, base) = design_input(&args.common, &args.set)?;
    if base.param(&s.param).is_none() {
        bail!(
            "--param {}: unknown; expected one of {}",
            s.param,
            PARAM_NAMES.join(", ")
        );
    }
    if s.steps == 0 || s.to.partial_cmp(&s.from) != Some(std::cmp::Ordering::Greater) {
        bail!(
            "--from {} --to {} --steps {}: need from < to and steps >= 1",
            s.from,
            s.to,
            s.steps
        );
    }
    let keys: Vec<&str> = evaluate(&base).iter().map(|q| q.key).collect();
    let at = |x: f64| -> anyhow::Result<Vec<Option<f64>>> {
        let mut i = base;
        i.set(&s.param, x).map_err(anyhow::Error::msg)?;
        Ok(evaluate(&i).iter().map(|q| q.ray_traced).collect())
    };
    let step = (s.to - s.from) / s.steps as f64;
    let hstep = step * 1e-3;
    let mut header = vec![s.param.clone()];
    for k in &keys {
        header.push(k.to_string());
        header.push(format!("d_{k}_per_{}", s.param));
    }
    println!("{}", header.join(","));
    let mut sums = vec![0.0; keys.len()];
    let mut counts = vec![0usize; keys.len()];
    let cell = |x: Option<f64>| x.map_or(String::new(), |x| format!("{x:.6}"));
    for i in 0..=s.steps {
        let x = s.from + step * i as f64;
        let (v, vp, vm) = (at(x)?, at(x + hstep)?, at(x - hstep)?);
        let mut row = vec![format!("{x:.6}")];
        for j in 0..keys.len() {
            let rate = vp[j].zip(vm[j]).map(|(p, m)| (p - m) / (2.0 * hstep));
            if let Some(r) = rate {
                sums[j] += r.abs();
                counts[j] += 1;
            }
            row.push(cell(v[j]));
            row.push(cell(rate));
        }
        println!("{}", row.join(","));
    }
    let mut row = vec!["mean_abs_rate".to_string()];
    for j in 0..keys.len() {
        row.push(String::new());
        row.push(cell((counts[j] > 0).then(|| sums[j] / counts[j] as f64)));
    }
    println!("{}", row.join(","));
    Ok(())
}

fn run_optimize(args: &DesignArgs, o: &OptimizeArgs) -> anyhow::Result<()> {
    let rig_path = args
        .common
        .rig
        .clone()
        .context("design optimize needs --rig FILE (the starting design)")?;
    let rig = crate::optics::load_rig(&rig_path)?;
    if o.out.exists() && !o.force {
        bail!(
            "{} exists: refusing to overwrite it (pass --force to replace it)",
            o.out.display()
        );
    }
    let pipes: Vec<Pipe> = o
        .pipe
        .split(',')
        .map(|p| Pipe::parse(p.trim()).map_err(anyhow::Error::msg))
        .collect::<anyhow::Result<_>>()?;
    if pipes.len() != 2 {
        bail!(
            "--pipe {}: expected two pipes, smaller first (e.g. 2-7/8,3-1/2)",
            o.pipe
        );
    }
    let free: Vec<String> = o.free.split(',').map(|s| s.trim().to_string()).collect();
    let goal = OptimizeGoal {
        small: pipes[0],
        large: pipes[1],
        teeth: o.teeth,
    };
    let result = optimize(&rig, &free, &goal).map_err(anyhow::Error::msg)?;
    let text = toml::to_string_pretty(&result.rig)?;
    let header = format!(
        "# Written by `threadgauge design optimize` from {} (free: {}).\n# {}\n",
        rig_path.display(),
        free.join(","),
        result.summary
    );
    crate::base::write_atomic(&o.out, format!("{header}{text}").as_bytes())
        .with_context(|| format!("writing {}", o.out.display()))?;
    println!("{}", result.summary);
    println!("wrote {}", o.out.display());
    Ok(())
}
