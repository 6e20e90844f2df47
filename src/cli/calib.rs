//! `threadgauge calib`: solve and verify calibrations (capture: see issue 5, not built yet).

use anyhow::{bail, Context};
use clap::{Args, Subcommand};
use serde_json::json;
use std::path::{Path, PathBuf};

use crate::calib::camera::SolveOptions;
use crate::calib::model::Provenance;
use crate::calib::target::{parse_pattern_size, Checkerboard, Target};
use crate::calib::workflow;
use crate::optics::rig::Rig;

/// Calibration subcommands.
#[derive(Debug, Subcommand)]
pub enum CalibCommand {
    /// Solve a camera (--images) or stereo (--left/--right, --split-halves) calibration.
    Solve(SolveArgs),
    /// Check a calibration against a dot target: dot-to-dot distances vs nominal.
    Verify(VerifyArgs),
    /// Record a calibration capture (only `--camera sim` so far: the twin renders the target).
    Capture(CaptureArgs),
    /// Solve the prism faces from a setting-ring capture (`simulate --ring`).
    Faces(super::calib_faces::FacesArgs),
}

/// Arguments of `calib capture`.
#[derive(Debug, Args)]
pub struct CaptureArgs {
    /// Camera id; only `sim` (the digital twin) is supported yet.
    #[arg(long)]
    pub camera: String,
    /// Target TOML file.
    #[arg(long)]
    pub target: PathBuf,
    /// Rig file (the twin's optics).
    #[arg(long, default_value = "hw/rigs/reference.toml")]
    pub rig: PathBuf,
    /// Output capture directory (must not hold a capture).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of views.
    #[arg(long, default_value_t = 20)]
    pub frames: usize,
    /// Tilt range of the views, degrees (min,max).
    #[arg(long, value_delimiter = ',', default_values_t = [28.0, 45.0])]
    pub tilt_deg: Vec<f64>,
    /// Seed of the poses and the noise.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
}

/// Arguments of `calib solve`.
#[derive(Debug, Args)]
pub struct SolveArgs {
    /// Folder of images or a capture directory (single camera, or the rig with --split-halves).
    #[arg(long)]
    pub images: Option<PathBuf>,
    /// Left camera's images (stereo; paired with --right by sorted order).
    #[arg(long, requires = "right")]
    pub left: Option<PathBuf>,
    /// Right camera's images (stereo).
    #[arg(long, requires = "left")]
    pub right: Option<PathBuf>,
    /// Treat each image as the rig's two virtual cameras (split from the rig file).
    #[arg(long)]
    pub split_halves: bool,
    /// With --split-halves: solve separate intrinsics for the two virtual cameras (default: one
    /// set, shared, as they are one real lens seen through flat mirrors).
    #[arg(long, requires = "split_halves")]
    pub separate_intrinsics: bool,
    /// Rig file (for --split-halves when the capture records none; also gives the prism design).
    #[arg(long)]
    pub rig: Option<PathBuf>,
    /// Target TOML file (calib/targets/*.toml); not needed for captures that record one.
    #[arg(long)]
    pub target: Option<PathBuf>,
    /// Checkerboard inner corners COLSxROWS (instead of --target).
    #[arg(long)]
    pub checkerboard: Option<String>,
    /// Checkerboard square size, mm (with --checkerboard).
    #[arg(long, default_value_t = 25.0)]
    pub square: f64,
    /// Camera model: `brown-conrady` (k1 k2 p1 p2 k3, no skew) or `zhang` (skew, k1 k2).
    #[arg(long, default_value = "brown-conrady")]
    pub model: String,
    /// Parameters to hold fixed, comma-separated (fx, fy, cx, cy, skew, k1, k2, p1, p2, k3).
    #[arg(long, value_delimiter = ',')]
    pub fix: Vec<String>,
    /// Output calibration file.
    #[arg(long)]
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
    #[arg(long)]
    pub images: PathBuf,
    /// Dot target TOML (not needed for captures that record one).
    #[arg(long)]
    pub target: Option<PathBuf>,
    /// Calibration file to check.
    #[arg(long)]
    pub calib: PathBuf,
    /// Histogram of the distance errors (PNG); default: verify-histogram.png beside --calib.
    #[arg(long)]
    pub plot: Option<PathBuf>,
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

fn options(a: &SolveArgs) -> anyhow::Result<SolveOptions> {
    let base = match a.model.as_str() {
        "brown-conrady" => SolveOptions::brown_conrady(),
        "zhang" => SolveOptions::zhang(),
        m => bail!("--model {m}: expected `brown-conrady` or `zhang`"),
    };
    let names: Vec<&str> = a.fix.iter().map(String::as_str).collect();
    Ok(base.fix(&names)?)
}

fn resolve_target(
    file: Option<&Path>,
    cb: Option<&str>,
    square: f64,
    recorded: Option<&Target>,
) -> anyhow::Result<(Target, String)> {
    if let Some(f) = file {
        let t = Target::load(f)?;
        return Ok((t, f.display().to_string()));
    }
    if let Some(s) = cb {
        let (cols, rows) = parse_pattern_size(s)?;
        if square.is_nan() || square <= 0.0 {
            bail!("--square {square}: expected a positive size in mm");
        }
        let t = Target::Checkerboard(Checkerboard {
            cols,
            rows,
            square_mm: square,
            accuracy_um: None,
        });
        let d = t.describe();
        return Ok((t, d));
    }
    if let Some(t) = recorded {
        return Ok((
            t.clone(),
            format!("{} (recorded in the capture manifest)", t.describe()),
        ));
    }
    bail!("no target: pass --target FILE or --checkerboard COLSxROWS --square MM (the images record none)")
}

fn run_solve(a: SolveArgs) -> anyhow::Result<()> {
    let opts = options(&a)?;
    if a.out.exists() && !a.force {
        bail!(
            "{} exists: refusing to overwrite it (pass --force to replace it)",
            a.out.display()
        );
    }
    let date = crate::capture::now_iso8601();
    if let (Some(l), Some(r)) = (&a.left, &a.right) {
        let sl = workflow::load_image_set(l)?;
        let sr = workflow::load_image_set(r)?;
        let (target, tdesc) = resolve_target(
            a.target.as_deref(),
            a.checkerboard.as_deref(),
            a.square,
            sl.target.as_ref(),
        )?;
        let rig = load_rig(a.rig.as_deref(), sl.rig.as_ref())?;
        let (st, pairs, rejected) =
            workflow::solve_stereo((&sl, None), (&sr, None), &target, &opts)?;
        let full = [0, sl.size[0]];
        return finish_stereo(
            &a,
            st,
            pairs,
            rejected,
            sl.size,
            (full, full),
            rig.as_ref(),
            tdesc,
            date,
        );
    }
    let Some(dir) = &a.images else {
        bail!("no images: pass --images DIR, or --left DIR --right DIR");
    };
    let set = workflow::load_image_set(dir)?;
    let (target, tdesc) = resolve_target(
        a.target.as_deref(),
        a.checkerboard.as_deref(),
        a.square,
        set.target.as_ref(),
    )?;
    if a.split_halves {
        let rig = load_rig(a.rig.as_deref(), set.rig.as_ref())?
            .context("--split-halves needs the rig: pass --rig FILE (the capture records none)")?;
        if rig.camera.width_px != set.size[0] || rig.camera.height_px != set.size[1] {
            bail!(
                "rig `{}` has a {}x{} sensor but the images are {}x{}",
                rig.name,
                rig.camera.width_px,
                rig.camera.height_px,
                set.size[0],
                set.size[1]
            );
        }
        let cols = workflow::split_columns(&rig);
        let opts = opts.shared(!a.separate_intrinsics);
        let (st, pairs, rejected) =
            workflow::solve_stereo((&set, Some(cols.0)), (&set, Some(cols.1)), &target, &opts)?;
        return finish_stereo(
            &a,
            st,
            pairs,
            rejected,
            set.size,
            cols,
            Some(&rig),
            tdesc,
            date,
        );
    }
    let (cal, views, rejected) = workflow::solve_mono(&set, &target, &opts)?;
    let k = cal.intrinsics;
    let prov = Provenance {
        source: "solved".into(),
        target: Some(tdesc),
        images: views.iter().map(|v| v.name.clone()).collect(),
        rms_px: Some(cal.rms_px),
        per_image_rms_px: cal.per_image_rms_px.clone(),
        date,
        command: command_line(),
        notes: rejected
            .iter()
            .map(|(n, r)| format!("rejected {n}: {r}"))
            .collect(),
    };
    let std: serde_json::Map<String, serde_json::Value> = crate::calib::camera::INTRINSIC_NAMES
        .iter()
        .zip(cal.std_devs)
        .map(|(n, s)| (n.to_string(), json!(s)))
        .collect();
    let outliers: Vec<&str> = cal
        .outliers
        .iter()
        .map(|&i| views[i].name.as_str())
        .collect();
    let file = json!({
        "format_version": 1,
        "kind": "camera",
        "image_size": set.size,
        "intrinsics": k,
        "std_devs": std,
        "outlier_images": outliers,
        "provenance": prov,
    });
    crate::capture::write_atomic(&a.out, serde_json::to_string_pretty(&file)?.as_bytes())
        .with_context(|| format!("writing {}", a.out.display()))?;
    let report = json!({
        "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy, "skew": k.skew, "dist": k.dist,
        "rms_px": cal.rms_px, "images_used": views.len(),
        "per_image_rms_px": cal.per_image_rms_px, "std_devs": file["std_devs"], "outlier_images": outliers,
        "rejected": rejected.iter().map(|(n, r)| json!({"image": n, "reason": r})).collect::<Vec<_>>(),
        "out": a.out,
    });
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "camera calibration from {} of {} images ({})",
            views.len(),
            set.images.len(),
            file["provenance"]["target"]
        );
        println!(
            "  fx {:.3} fy {:.3} cx {:.3} cy {:.3} skew {:.4}",
            k.fx, k.fy, k.cx, k.cy, k.skew
        );
        println!("  dist [k1 k2 p1 p2 k3] {:?}", k.dist);
        println!("  std  {:?}", cal.std_devs);
        println!("  rms {:.4} px; outlier images: {:?}", cal.rms_px, outliers);
        for (n, r) in &rejected {
            println!("  rejected {n}: {r}");
        }
        println!("wrote {}", a.out.display());
    }
    Ok(())
}

fn load_rig(file: Option<&Path>, recorded: Option<&Rig>) -> anyhow::Result<Option<Rig>> {
    match file {
        Some(f) => Ok(Some(Rig::load(f)?)),
        None => Ok(recorded.cloned()),
    }
}

#[allow(clippy::too_many_arguments)]
fn finish_stereo(
    a: &SolveArgs,
    st: crate::calib::stereo::StereoCalibration,
    pairs: Vec<crate::calib::stereo::StereoView>,
    rejected: Vec<(String, String)>,
    size: [u32; 2],
    cols: ([u32; 2], [u32; 2]),
    rig: Option<&Rig>,
    tdesc: String,
    date: String,
) -> anyhow::Result<()> {
    let prov = Provenance {
        source: "solved".into(),
        target: Some(tdesc),
        images: pairs.iter().map(|v| v.name.clone()).collect(),
        rms_px: Some(st.rms_px),
        per_image_rms_px: st.per_view_rms_px.clone(),
        date,
        command: command_line(),
        notes: rejected
            .iter()
            .map(|(n, r)| format!("rejected {n}: {r}"))
            .collect(),
    };
    let cal = workflow::build_calibration(&st, size, cols, rig, prov);
    cal.save(&a.out, a.force)?;
    let rvec = nalgebra::Rotation3::from_matrix_unchecked(st.right_from_left.r()).scaled_axis();
    let outliers: Vec<&str> = st
        .outliers
        .iter()
        .map(|&i| pairs[i].name.as_str())
        .collect();
    let report = json!({
        "left": st.left, "right": st.right,
        "rotation_vector": [rvec.x, rvec.y, rvec.z],
        "translation": st.right_from_left.translation,
        "baseline": st.baseline_mm,
        "rms_px": st.rms_px,
        "images_used": pairs.len(),
        "per_image_rms_px": st.per_view_rms_px,
        "pose_std_devs": st.pose_std_devs,
        "essential": st.essential.transpose().as_slice(),
        "fundamental": st.fundamental.transpose().as_slice(),
        "outlier_images": outliers,
        "out": a.out,
    });
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!("stereo calibration from {} views", pairs.len());
        for (n, k) in [("left ", st.left), ("right", st.right)] {
            println!(
                "  {n} fx {:.3} fy {:.3} cx {:.3} cy {:.3} dist {:?}",
                k.fx, k.fy, k.cx, k.cy, k.dist
            );
        }
        println!(
            "  R (rotation vector, rad) {:?}  T (mm) {:?}",
            [rvec.x, rvec.y, rvec.z],
            st.right_from_left.translation
        );
        println!(
            "  baseline {:.4} mm; rms {:.4} px; outlier views: {:?}",
            st.baseline_mm, st.rms_px, outliers
        );
        for (n, r) in &rejected {
            println!("  rejected {n}: {r}");
        }
        println!("wrote {}", a.out.display());
    }
    Ok(())
}

fn run_verify(a: VerifyArgs) -> anyhow::Result<()> {
    let set = workflow::load_image_set(&a.images)?;
    let (target, _) = resolve_target(a.target.as_deref(), None, 0.0, set.target.as_ref())?;
    let Target::Dots(dots) = &target else {
        bail!(
            "calib verify needs a dot-grid target (kind = \"dots\"), got {}",
            target.describe()
        );
    };
    let cal = crate::calib::model::Calibration::load(&a.calib)?;
    let rep = crate::calib::verify::verify_dots(&set, dots, &cal)?;
    let plot = a
        .plot
        .clone()
        .unwrap_or_else(|| a.calib.with_file_name("verify-histogram.png"));
    crate::calib::verify::histogram_png(&rep.errors_um, &plot)?;
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&json!({
                "distances": rep.errors_um.len(), "max_error_um": rep.max_error_um, "mean_error_um": rep.mean_error_um,
                "rms_error_um": rep.rms_error_um, "images_used": rep.images_used, "rejected": rep.rejected, "histogram": plot,
            }))?
        );
    } else {
        println!(
            "dot-target check of {} on {} images: {} distances",
            a.calib.display(),
            rep.images_used.len(),
            rep.errors_um.len()
        );
        println!(
            "  max {:.2} um, mean {:.2} um, rms {:.2} um",
            rep.max_error_um, rep.mean_error_um, rep.rms_error_um
        );
        println!("  histogram: {}", plot.display());
    }
    Ok(())
}

fn run_capture(a: CaptureArgs) -> anyhow::Result<()> {
    if a.camera != "sim" {
        bail!("calib capture --camera {}: only `sim` is supported yet (live capture from real cameras is not built)", a.camera);
    }
    let [t0, t1] = a.tilt_deg[..] else {
        bail!(
            "--tilt-deg: expected MIN,MAX in degrees, got {:?}",
            a.tilt_deg
        );
    };
    let target = Target::load(&a.target)?;
    let rig = Rig::load(&a.rig)?;
    let probe = crate::optics::Probe::new(&rig);
    let poses = crate::sim::target::poses_with_tilt(&probe, &target, a.frames, a.seed, [t0, t1]);
    let m = crate::sim::target::render_target_capture(
        &rig,
        &target,
        &poses,
        &crate::sim::target::TargetRenderOptions::default(),
        a.seed * 1000,
        &a.out,
    )?;
    println!(
        "rendered {} views of {} into {}",
        m.frames.len(),
        target.describe(),
        a.out.display()
    );
    Ok(())
}
