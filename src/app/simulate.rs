//! Rendering captures with the digital twin: thread captures, setting-ring captures and
//! calibration-target captures, with the typed result `simulate` prints.

use crate::app::error::{AppError, Context};
use crate::app::output::format_version;
use crate::sim::{write_capture, SimOptions, Simulator};
use crate::thread::spec::{Dent, InternalThread, ThreadErrors, ThreadForm};
/// The laser pattern and pipe size of [`SimulateOptions`].
pub use crate::{sim::LaserMode, thread::spec::PipeSize};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Calibration target to render instead of the thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TargetKind {
    /// A checkerboard (9 x 13 squares of 1.8 mm).
    Checkerboard,
    /// A dot grid (7 x 9 dots, 2 mm pitch).
    Dots,
}

/// What `simulate` renders and how.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulateOptions {
    /// Rig file (hw/rigs/*.toml).
    pub rig: PathBuf,
    /// Thread form: api-10rd, api-8rd or buttress.
    pub thread: String,
    /// Number of frames.
    pub frames: u64,
    /// Seed of noise and speckle.
    pub seed: u64,
    /// Read noise, 1-sigma, DN of the output depth.
    pub noise: f64,
    /// Radial offset of the probe axis from the pipe axis, mm (overrides the rig's).
    pub offset_mm: Option<f64>,
    /// Tilt of the probe axis against the pipe axis, degrees (overrides the rig's).
    pub tilt_deg: Option<f64>,
    /// Deliberate lead error, mm per inch.
    pub lead_error_mm_per_in: f64,
    /// Deliberate taper error on diameter, mm/m.
    pub taper_error_mm_per_m: f64,
    /// Deliberate thread height error, mm.
    pub height_error_mm: f64,
    /// A dent of this depth (mm), 1 mm radius, in the middle of face 0's view.
    pub dent_mm: Option<f64>,
    /// Probe rotation about its axis between frames, degrees.
    pub rotate_deg_per_frame: f64,
    /// Laser state of the frames.
    pub laser: LaserMode,
    /// Pipe size.
    pub pipe: PipeSize,
    /// Render calibration target images instead (laser off).
    pub target: Option<TargetKind>,
    /// Render a plain setting ring of this bore diameter (mm) instead of the thread.
    pub ring: Option<f64>,
    /// Output capture directory (must not hold a capture yet).
    pub out: PathBuf,
}

impl SimulateOptions {
    /// Defaults of `simulate` for a rig and an output directory: one laser-on frame of an
    /// API 10-round 2-7/8 in box, seed 0, 2 DN read noise.
    pub fn new(rig: PathBuf, out: PathBuf) -> SimulateOptions {
        SimulateOptions {
            rig,
            thread: "api-10rd".into(),
            frames: 1,
            seed: 0,
            noise: 2.0,
            offset_mm: None,
            tilt_deg: None,
            lead_error_mm_per_in: 0.0,
            taper_error_mm_per_m: 0.0,
            height_error_mm: 0.0,
            dent_mm: None,
            rotate_deg_per_frame: 0.0,
            laser: LaserMode::On,
            pipe: PipeSize::Tubing2_7_8,
            target: None,
            ring: None,
            out,
        }
    }
}

/// What a capture holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CaptureKind {
    /// A thread.
    Thread,
    /// A plain setting ring.
    Ring,
    /// Calibration target images.
    Target,
}

/// The result of `simulate`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimulateReport {
    /// [`crate::app::output::OUTPUT_FORMAT_VERSION`].
    #[serde(default = "format_version")]
    pub format_version: u32,
    /// What was rendered.
    pub kind: CaptureKind,
    /// What was rendered, in words (thread form, ring diameter or target).
    pub what: String,
    /// Frames written.
    pub frames: usize,
    /// The capture directory.
    pub out: String,
    /// Files of the capture next to frames/.
    pub files: Vec<String>,
    /// Wall-clock time of the rendering, seconds.
    pub render_s: f64,
}

/// Builds the simulator the options describe (the thread, with the rig's placement overridden).
pub fn build_simulator(o: &SimulateOptions) -> Result<Simulator, AppError> {
    let mut rig = crate::optics::load_rig(&o.rig)?;
    if let Some(r) = o.offset_mm {
        if !(r.is_finite() && r.abs() <= 5.0) {
            return Err(AppError::Invalid(format!(
                "--offset-mm {r}: expected a radial offset between -5 and 5 mm"
            )));
        }
        rig.placement.radial_offset_mm = r;
    }
    if let Some(t) = o.tilt_deg {
        if !(t.is_finite() && t.abs() <= 3.0) {
            return Err(AppError::Invalid(format!(
                "--tilt-deg {t}: expected a tilt between -3 and 3 degrees"
            )));
        }
        rig.placement.tilt_deg = t;
    }
    rig.validate(&o.rig)?;
    check_noise(o.noise)?;
    if o.frames == 0 || o.frames > 100_000 {
        return Err(AppError::Invalid(format!(
            "--frames {}: expected 1 to 100000 frames",
            o.frames
        )));
    }
    let form = ThreadForm::parse(&o.thread).context_with(|| "--thread")?;
    let mut errors = ThreadErrors {
        lead_error_mm_per_in: o.lead_error_mm_per_in,
        taper_error_mm_per_m: o.taper_error_mm_per_m,
        height_error_mm: o.height_error_mm,
        dent: None,
    };
    let options = SimOptions {
        seed: o.seed,
        noise_dn: o.noise,
        rotate_deg_per_frame: o.rotate_deg_per_frame,
        ..SimOptions::default()
    };
    if let Some(depth) = o.dent_mm {
        // Place the dent on face 0's lit curve, in the middle of the view (frame 0).
        let plain = InternalThread::new(form, o.pipe, errors)?;
        let sim = Simulator::new(&rig, plain, options)?;
        let pose = sim.pose(0);
        let pipe_from_probe = pose.pipe_from_probe();
        let sections = sim.lit_sections(&pose);
        let mid = sections
            .first()
            .and_then(|s| s.points_probe.get(s.points_probe.len() / 2).copied())
            .ok_or_else(|| {
                AppError::Invalid("--dent-mm: face 0 shows no lit wall to place the dent on".into())
            })?;
        let p = pipe_from_probe * mid;
        errors.dent = Some(Dent {
            axial_mm: p.z,
            azimuth_deg: p.y.atan2(p.x).to_degrees(),
            depth_mm: depth,
            radius_mm: 1.0,
        });
    }
    let thread = InternalThread::new(form, o.pipe, errors)?;
    Ok(Simulator::new(&rig, thread, options)?)
}

fn check_noise(noise: f64) -> Result<(), AppError> {
    if !(noise.is_finite() && (0.0..=100.0).contains(&noise)) {
        return Err(AppError::Invalid(format!(
            "--noise {noise}: expected a read noise between 0 and 100 DN"
        )));
    }
    Ok(())
}

/// Length of a rendered setting ring's bore, mm (covers every lit wall point of the rigs here).
pub const RING_LENGTH_MM: f64 = 80.0;

/// Renders the capture; `on_frame(done, total)` is called after each rendered frame. A
/// refused or failed run leaves nothing behind: an output directory it created is removed.
pub fn simulate(
    o: &SimulateOptions,
    on_frame: impl FnMut(u64, u64),
) -> Result<SimulateReport, AppError> {
    let existed = std::fs::symlink_metadata(&o.out).is_ok();
    let result = simulate_into(o, on_frame);
    if result.is_err() && !existed {
        if let Err(e) = std::fs::remove_dir_all(&o.out) {
            if e.kind() != std::io::ErrorKind::NotFound {
                tracing::warn!("removing the unfinished capture {}: {e}", o.out.display());
            }
        }
    }
    result
}

fn simulate_into(
    o: &SimulateOptions,
    mut on_frame: impl FnMut(u64, u64),
) -> Result<SimulateReport, AppError> {
    if let Some(t) = o.target {
        return render_target(o, t);
    }
    let mut sim = build_simulator(o)?;
    if let Some(d) = o.ring {
        sim = sim
            .with_ring(crate::sim::SettingRing {
                diameter_mm: d,
                length_mm: RING_LENGTH_MM,
            })
            .context_with(|| format!("--ring {d}"))?;
    }
    let t0 = std::time::Instant::now();
    let n = o.frames;
    let manifest = write_capture(&sim, &o.out, n, o.laser, |seq| on_frame(seq + 1, n))
        .context_with(|| format!("writing capture {}", o.out.display()))?;
    let mut files: Vec<String> = [
        "manifest.json",
        "frames.jsonl",
        "frames/",
        "truth.jsonl",
        "calib.json",
    ]
    .map(String::from)
    .to_vec();
    let (kind, what) = match o.ring {
        Some(d) => {
            files.push("ring.json".into());
            (CaptureKind::Ring, format!("a setting ring D={d} mm"))
        }
        None => (CaptureKind::Thread, o.thread.clone()),
    };
    Ok(SimulateReport {
        format_version: format_version(),
        kind,
        what,
        frames: manifest.frames_written as usize,
        out: o.out.display().to_string(),
        files,
        render_s: t0.elapsed().as_secs_f64(),
    })
}

/// Renders calibration target images (laser off), one target pose per frame.
fn render_target(o: &SimulateOptions, kind: TargetKind) -> Result<SimulateReport, AppError> {
    use crate::calib::target::{Checkerboard, DotGrid, Target};
    use crate::sim::target::{
        calibration_poses, poses_with_tilt, render_target_capture, TargetRenderOptions,
    };
    let rig = crate::optics::load_rig(&o.rig)?;
    check_noise(o.noise)?;
    if o.frames == 0 || o.frames > 1000 {
        return Err(AppError::Invalid(format!(
            "--frames {}: expected 1 to 1000 target frames",
            o.frames
        )));
    }
    let probe = crate::optics::Probe::new(&rig);
    let n = o.frames as usize;
    let (target, poses) = match kind {
        TargetKind::Checkerboard => {
            let t = Target::Checkerboard(Checkerboard {
                cols: 9,
                rows: 13,
                square_mm: 1.8,
                accuracy_um: Some(1.0),
            });
            let poses = calibration_poses(&probe, &t, n, o.seed);
            (t, poses)
        }
        TargetKind::Dots => {
            let t = Target::Dots(DotGrid {
                cols: 7,
                rows: 9,
                pitch_mm: 2.0,
                dot_diameter_mm: 0.8,
                accuracy_um: Some(1.5),
            });
            let poses = poses_with_tilt(&probe, &t, n, o.seed, [0.0, 15.0]);
            (t, poses)
        }
    };
    let opts = TargetRenderOptions {
        noise_dn: o.noise,
        ..TargetRenderOptions::default()
    };
    let t0 = std::time::Instant::now();
    let m = render_target_capture(&rig, &target, &poses, &opts, o.seed, &o.out)
        .context_with(|| format!("writing target capture {}", o.out.display()))?;
    Ok(SimulateReport {
        format_version: format_version(),
        kind: CaptureKind::Target,
        what: target.describe(),
        frames: m.frames_written as usize,
        out: o.out.display().to_string(),
        files: [
            "manifest.json",
            "frames.jsonl",
            "frames/",
            "calib.json",
            "target_truth.json",
        ]
        .map(String::from)
        .to_vec(),
        render_s: t0.elapsed().as_secs_f64(),
    })
}
