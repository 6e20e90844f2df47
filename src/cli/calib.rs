//! `threadgauge calib`: capture sessions, solve and verify calibrations.

use anyhow::{bail, Context};
use clap::{Args, Subcommand};
use serde_json::json;
use std::path::{Path, PathBuf};

use crate::base::rig::Rig;
use crate::base::Provenance;
use crate::calib::camera::SolveOptions;
use crate::calib::target::{parse_pattern_size, Checkerboard, Target};
use crate::calib::workflow;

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
    #[arg(long)]
    pub camera: String,
    /// Target TOML file.
    #[arg(long)]
    pub target: PathBuf,
    /// Rig file: the target is then detected in both virtual cameras' halves of every frame
    /// (and the rig is recorded). Default for `sim`: hw/rigs/reference.toml.
    #[arg(long)]
    pub rig: Option<PathBuf>,
    /// Laser controller port, or `emulator`: switched off, and kept off, for the session.
    #[arg(long)]
    pub laser: Option<String>,
    /// Output capture directory (must not hold a capture).
    #[arg(long)]
    pub out: PathBuf,
    /// Stop when this many views are kept.
    #[arg(long, default_value_t = 20)]
    pub views: usize,
    /// Stop after examining this many frames.
    #[arg(long, default_value_t = 600)]
    pub max_frames: u64,
    /// Enable libaravis's in-process Fake camera (genicam backend).
    #[arg(long)]
    pub fake: bool,
    /// sim: tilt range of the rendered poses, degrees (min,max).
    #[arg(long, value_delimiter = ',', default_values_t = [0.0, 45.0])]
    pub tilt_deg: Vec<f64>,
    /// sim: seed of the poses and the noise.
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

/// Provenance of a solved calibration: target, images used, residuals, date, command and the
/// images rejected.
fn provenance(
    target: String,
    images: Vec<String>,
    rms_px: f64,
    per_image_rms_px: Vec<f64>,
    date: String,
    rejected: &[(String, String)],
) -> Provenance {
    Provenance {
        source: "solved".into(),
        target: Some(target),
        images,
        rms_px: Some(rms_px),
        per_image_rms_px,
        date,
        command: command_line(),
        notes: rejected
            .iter()
            .map(|(n, r)| format!("rejected {n}: {r}"))
            .collect(),
    }
}

fn run_solve(a: SolveArgs) -> anyhow::Result<()> {
    let opts = options(&a)?;
    if a.out.exists() && !a.force {
        bail!(
            "{} exists: refusing to overwrite it (pass --force to replace it)",
            a.out.display()
        );
    }
    let date = crate::base::now_iso8601();
    // One set (a camera, or the rig's two halves), or a left and a right set.
    let (set, right) = match (&a.left, &a.right, &a.images) {
        (Some(l), Some(r), _) => (
            workflow::load_image_set(l)?,
            Some(workflow::load_image_set(r)?),
        ),
        (_, _, Some(dir)) => (workflow::load_image_set(dir)?, None),
        _ => bail!("no images: pass --images DIR, or --left DIR --right DIR"),
    };
    let (target, tdesc) = resolve_target(
        a.target.as_deref(),
        a.checkerboard.as_deref(),
        a.square,
        set.target.as_ref(),
    )?;
    let rig = load_rig(a.rig.as_deref(), set.rig.as_ref())?;
    // Stereo: the second set and its columns, the columns of both, the options.
    let stereo = if let Some(sr) = &right {
        let full = [0, set.size[0]];
        Some((sr, [None, None], (full, full), opts))
    } else if a.split_halves {
        let r = rig
            .as_ref()
            .context("--split-halves needs the rig: pass --rig FILE (the capture records none)")?;
        if r.camera.width_px != set.size[0] || r.camera.height_px != set.size[1] {
            bail!(
                "rig `{}` has a {}x{} sensor but the images are {}x{}",
                r.name,
                r.camera.width_px,
                r.camera.height_px,
                set.size[0],
                set.size[1]
            );
        }
        let cols = workflow::split_columns(r);
        let opts = opts.shared(!a.separate_intrinsics);
        Some((&set, [Some(cols.0), Some(cols.1)], cols, opts))
    } else {
        None
    };
    if let Some((second, [c0, c1], cols, opts)) = stereo {
        let (st, pairs, rejected) =
            workflow::solve_stereo((&set, c0), (second, c1), &target, &opts)?;
        return finish_stereo(
            &a,
            st,
            pairs,
            rejected,
            set.size,
            cols,
            rig.as_ref(),
            tdesc,
            date,
        );
    }
    let (cal, views, rejected) = workflow::solve_mono(&set, &target, &opts)?;
    let k = cal.intrinsics;
    let prov = provenance(
        tdesc,
        views.iter().map(|v| v.name.clone()).collect(),
        cal.rms_px,
        cal.per_image_rms_px.clone(),
        date,
        &rejected,
    );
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
    crate::base::write_atomic(&a.out, serde_json::to_string_pretty(&file)?.as_bytes())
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
        Some(f) => Ok(Some(crate::optics::load_rig(f)?)),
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
    let prov = provenance(
        tdesc,
        pairs.iter().map(|v| v.name.clone()).collect(),
        st.rms_px,
        st.per_view_rms_px.clone(),
        date,
        &rejected,
    );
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
    let cal = crate::base::Calibration::load(&a.calib)?;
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

/// Where a capture session's frames come from: a camera of any backend, or the twin.
enum FrameSource {
    Camera(Box<dyn crate::driver::camera::Camera>),
    Twin {
        field: crate::sim::target::RayField,
        poses: Vec<crate::base::RigidTransform>,
        target: Target,
        seed: u64,
        next: usize,
    },
}

impl FrameSource {
    /// The next frame, `None` at the end of the stream.
    fn next(&mut self) -> anyhow::Result<Option<crate::base::FrameImage>> {
        use crate::driver::camera::CameraError;
        match self {
            FrameSource::Camera(cam) => {
                // Frames lost while the previous one was being examined (a free-running camera
                // outpaces detection) are expected here: skip them, a few times in a row.
                let mut lost = 0;
                loop {
                    match cam.next_frame(std::time::Duration::from_secs(3)) {
                        Ok(f) => return Ok(Some(f.to_frame_image())),
                        Err(CameraError::EndOfStream { .. }) => return Ok(None),
                        Err(
                            e @ (CameraError::PoolExhausted { .. }
                            | CameraError::Incomplete { .. }
                            | CameraError::Timeout { .. }),
                        ) if lost < 10 => {
                            lost += 1;
                            if lost == 1 {
                                eprintln!("note: {e}");
                            }
                        }
                        Err(e) => return Err(e.into()),
                    }
                }
            }
            FrameSource::Twin {
                field,
                poses,
                target,
                seed,
                next,
            } => {
                let Some(pose) = poses.get(*next) else {
                    return Ok(None);
                };
                let img = crate::sim::target::render_target(
                    field,
                    target,
                    pose,
                    &crate::sim::target::TargetRenderOptions::default(),
                    *seed + *next as u64,
                );
                *next += 1;
                Ok(Some(img))
            }
        }
    }
}

/// Prints the coverage summary: redrawn in place on a terminal, plain lines otherwise.
struct Summary {
    tty: bool,
    drawn: usize,
}

impl Summary {
    fn show(&mut self, status: &str, cov: &crate::calib::session::Coverage) {
        use std::io::Write;
        let mut lines = vec![status.to_string()];
        lines.extend(cov.summary());
        let mut err = std::io::stderr().lock();
        if self.tty && self.drawn > 0 {
            let _ = write!(err, "\x1b[{}F\x1b[J", self.drawn);
        }
        for l in &lines {
            let _ = writeln!(err, "{l}");
        }
        self.drawn = lines.len();
    }
}

fn run_capture(a: CaptureArgs) -> anyhow::Result<()> {
    use crate::base::LaserState;
    use crate::calib::session::{view_bins, Coverage, CoverageRules};
    use crate::capture::{CameraInfo, CaptureWriter, FrameRecord, Manifest};
    use crate::driver::camera::{CameraConfig, LaserLine};
    use std::io::IsTerminal;
    if a.out.join("manifest.json").exists() || a.out.join("frames").exists() {
        bail!(
            "{} already holds a capture: refusing to overwrite recorded data",
            a.out.display()
        );
    }
    if a.views == 0 || a.max_frames == 0 {
        bail!("--views and --max-frames must be at least 1");
    }
    let target = Target::load(&a.target)?;
    let rig_path = match (&a.rig, a.camera.as_str()) {
        (Some(p), _) => Some(p.clone()),
        (None, "sim") => Some(PathBuf::from("hw/rigs/reference.toml")),
        (None, _) => None,
    };
    let rig = rig_path.as_deref().map(Rig::load).transpose()?;
    // The laser: off for the whole session (a lit line would spoil the target's image).
    let laser = match &a.laser {
        Some(p) => {
            let l = super::devices::open_laser(p, super::devices::EmulatorWiring::default())?;
            l.controller
                .off()
                .with_context(|| format!("switching the laser on {p} off"))?;
            Some(l)
        }
        None => None,
    };
    let t0 = std::time::Instant::now();
    let (mut source, mut info) = if a.camera == "sim" {
        let rig = rig.as_ref().context("--camera sim needs a rig")?;
        let [t_lo, t_hi] = a.tilt_deg[..] else {
            bail!(
                "--tilt-deg: expected MIN,MAX in degrees, got {:?}",
                a.tilt_deg
            );
        };
        let probe = crate::optics::Probe::new(rig);
        let poses = crate::sim::target::poses_with_tilt(
            &probe,
            &target,
            a.max_frames as usize,
            a.seed,
            [t_lo, t_hi],
        );
        let info = crate::sim::target::sim_camera_info(&probe);
        let field = crate::sim::target::RayField::new(&probe);
        let src = FrameSource::Twin {
            field,
            poses,
            target: target.clone(),
            seed: a.seed * 1000,
            next: 0,
        };
        (src, info)
    } else {
        super::devices::enable_fake(a.fake);
        let mut cam = crate::app::cameras::registry().open(&a.camera)?;
        let st = cam.configure(&CameraConfig::default())?;
        cam.attach_laser(LaserLine::new(if laser.is_some() {
            LaserState::Off
        } else {
            LaserState::Unknown
        }));
        cam.start()?;
        let info = CameraInfo {
            id: a.camera.clone(),
            width_px: st.width_px,
            height_px: st.height_px,
            bit_depth: st.pixel_format.bit_depth(),
            exposure_us: st.exposure_us,
            gain_db: st.gain_db,
        };
        (FrameSource::Camera(cam), info)
    };
    let rules = CoverageRules {
        min_views: a.views.min(CoverageRules::default().min_views),
        ..CoverageRules::default()
    };
    let mut cov = Coverage::new(rules);
    let mut summary = Summary {
        tty: std::io::stderr().is_terminal(),
        drawn: 0,
    };
    let obj = target.object_points();
    let mut writer: Option<CaptureWriter> = None;
    let (mut frames, mut found, mut announced) = (0u64, 0u64, false);
    let mut last_error = String::new();
    let end = loop {
        if cov.views >= a.views {
            break format!("{} views kept (--views {})", cov.views, a.views);
        }
        if frames >= a.max_frames {
            break format!("--max-frames {} reached", a.max_frames);
        }
        let Some(img) = source.next()? else {
            break "the camera's stream ended".to_string();
        };
        frames += 1;
        if frames == 1 && writer.is_none() {
            info.width_px = img.width();
            info.height_px = img.height();
        }
        let (w, h) = (img.width(), img.height());
        let scale = if img.is_16bit() { 255.0 / 65535.0 } else { 1.0 };
        let grey = crate::calib::detect::GreyImage::new(
            w as usize,
            h as usize,
            img.to_f32().into_iter().map(|v| v * scale).collect(),
        );
        // Detection areas: both virtual cameras of the rig, or the whole image.
        let areas: Vec<Option<[u32; 2]>> = match &rig {
            Some(r) if r.camera.width_px == w && r.camera.height_px == h => {
                let c = workflow::split_columns(r);
                vec![Some(c.0), Some(c.1)]
            }
            _ => vec![None],
        };
        let mut points = Vec::new();
        for ar in &areas {
            match workflow::detect_target(&grey, &target, *ar) {
                Ok(p) => points.push(p),
                Err(e) => {
                    last_error = e.to_string();
                    break;
                }
            }
        }
        let status = format!("frame {frames}: ");
        if points.len() < areas.len() {
            summary.show(&format!("{status}no target ({last_error})"), &cov);
            continue;
        }
        found += 1;
        let [c0, c1] = areas[0].unwrap_or([0, w]);
        let guess = match &rig {
            Some(r) => crate::optics::Probe::new(r).intrinsics,
            None => crate::base::Intrinsics {
                fx: f64::from(w),
                fy: f64::from(w),
                cx: (f64::from(w) - 1.0) / 2.0,
                cy: (f64::from(h) - 1.0) / 2.0,
                skew: 0.0,
                dist: [0.0; 5],
            },
        };
        let area = [f64::from(c0), 0.0, f64::from(c1), f64::from(h)];
        let Some(bins) = view_bins(&points[0], &obj, area, &guess, &rules) else {
            summary.show(&format!("{status}target found, pose not estimable"), &cov);
            continue;
        };
        if !cov.adds(&bins) {
            summary.show(&format!("{status}target found, adds no coverage"), &cov);
            continue;
        }
        if writer.is_none() {
            let manifest = Manifest {
                format_version: crate::capture::CAPTURE_FORMAT_VERSION,
                source: "calib-capture".into(),
                created: crate::base::now_iso8601(),
                rig: rig.clone(),
                camera: info.clone(),
                thread: None,
                target: Some(target.to_toml()),
                frames: Vec::new(),
                frames_failed: 0,
                complete: false,
            };
            writer = Some(CaptureWriter::create(&a.out, manifest)?);
        }
        if let Some(wr) = writer.as_mut() {
            wr.add_frame(
                &img,
                FrameRecord {
                    seq: frames - 1,
                    file: String::new(),
                    timestamp_us: t0.elapsed().as_micros() as u64,
                    device_timestamp_ns: None,
                    exposure_us: info.exposure_us,
                    laser: if laser.is_some() {
                        LaserState::Off
                    } else {
                        LaserState::Unknown
                    },
                    probe_rotation_deg: None,
                },
            )?;
        }
        cov.add(&bins);
        summary.show(&format!("{status}view kept"), &cov);
        if cov.enough() && !announced {
            announced = true;
            eprintln!(
                "enough views collected for a calibration ({} views); continuing to --views {}",
                cov.views, a.views
            );
            summary.drawn = 0;
        }
    };
    if let FrameSource::Camera(cam) = &mut source {
        let _ = cam.stop();
    }
    if let Some(l) = laser {
        l.close()?;
    }
    let Some(wr) = writer else {
        bail!(
            "no target found in {frames} frames ({}; last: {}); nothing written to {}",
            target.describe(),
            if last_error.is_empty() {
                "no frames"
            } else {
                &last_error
            },
            a.out.display()
        );
    };
    let m = wr.finish()?;
    println!(
        "{end}: target found in {found} of {frames} frames, {} views kept in {}{}",
        m.frames.len(),
        a.out.display(),
        if cov.enough() {
            " (enough for a calibration)"
        } else {
            " (NOT enough for a good calibration: see the coverage above)"
        }
    );
    Ok(())
}
