//! Rendering captures with the digital twin: thread captures, setting-ring captures and
//! calibration-target captures, with the typed result `simulate` prints.

use crate::app::error::{AppError, Context};
use crate::app::output::format_version;
use crate::sim::scan::{render_scan, ScanError, ScanOptions};
use crate::sim::{write_capture, SimOptions, Simulator};
use crate::thread::connection_form::BoxGeometry;
use crate::thread::spec::{InternalThread, ThreadErrors, ThreadForm};
/// The scan range, stage errors and errors along the length of [`SimulateOptions`].
pub use crate::{
    sim::scan::{ScanRange, HOME_PRISM_Z_MM},
    sim::stage::StageErrors,
    thread::connection_form::{
        Chatter, ConnectionErrors, LocalHeight, LocalLead, Ovality, PeriodicLead, TaperChange,
        TornCrest,
    },
    thread::spec::Dent,
};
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
    /// Render a scan of a whole box instead of single frames at the rig's placement.
    pub scan: Option<ScanRequest>,
    /// Errors along the length of the box (with `scan` only).
    pub connection_errors: ConnectionErrors,
    /// Render at this fraction of the rig camera's resolution (pixels binned: the optics stay),
    /// 0.1 to 1.
    pub pixel_scale: f64,
    /// Output capture directory (must not hold a capture yet).
    pub out: PathBuf,
}

/// A scan of a whole box (`simulate --scan`).
#[derive(Debug, Clone, PartialEq)]
pub struct ScanRequest {
    /// The stage positions.
    pub range: ScanRange,
    /// Frames rendered at each position (turned `rotate_deg_per_frame` between them).
    pub frames_per_position: u32,
    /// The stage's errors.
    pub stage: StageErrors,
    /// Pipe z of the prism base plane at stage travel 0, mm.
    pub home_mm: f64,
    /// The box's shape (None: [`BoxGeometry::api`] of the form and pipe).
    pub geometry: Option<BoxGeometry>,
    /// Azimuth of the truth's connection figures, degrees.
    pub truth_azimuth_deg: f64,
}

impl ScanRequest {
    /// A full scan, one frame per position, a perfect stage, home at the box face.
    pub fn full() -> ScanRequest {
        ScanRequest {
            range: ScanRange::Full,
            frames_per_position: 1,
            stage: StageErrors::default(),
            home_mm: HOME_PRISM_Z_MM,
            geometry: None,
            truth_azimuth_deg: 0.0,
        }
    }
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
            scan: None,
            connection_errors: ConnectionErrors::default(),
            pixel_scale: 1.0,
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
    /// The scan's layout, for a scan capture.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scan: Option<ScanLayout>,
}

/// How a scan capture was laid out (`SimulateReport.scan`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScanLayout {
    /// Stage positions visited.
    pub positions: usize,
    /// First and last commanded travel, mm.
    pub travel_mm: [f64; 2],
    /// Step between positions, mm.
    pub step_mm: f64,
    /// Shortest axial extent of wall one face sees, mm.
    pub face_view_mm: f64,
    /// Overlap of successive positions per face, mm.
    pub overlap_mm: f64,
    /// Frames per position.
    pub frames_per_position: u32,
    /// Full-crest length of the truth, mm (None without a full-crest thread).
    pub full_crest_length_mm: Option<f64>,
}

fn scan_error(e: ScanError) -> AppError {
    match e {
        ScanError::Invalid(m) => AppError::Invalid(format!("--scan: {m}")),
        ScanError::Sim(e) => AppError::Sim(e),
        ScanError::Capture(e) => AppError::Capture(e),
    }
}

/// The rig binned to `scale` of its resolution: fewer, larger pixels on the same sensor.
fn scaled_rig(
    mut rig: crate::base::rig::Rig,
    scale: f64,
) -> Result<crate::base::rig::Rig, AppError> {
    if !(scale.is_finite() && (0.1..=1.0).contains(&scale)) {
        return Err(AppError::Invalid(format!(
            "--pixel-scale {scale}: expected 0.1 to 1"
        )));
    }
    if scale == 1.0 {
        return Ok(rig);
    }
    let c = &mut rig.camera;
    let w = ((c.width_px as f64 * scale / 2.0).round() * 2.0).max(2.0);
    let k = w / c.width_px as f64;
    let h = (c.height_px as f64 * k).round().max(1.0);
    c.principal_point_px = [
        (c.principal_point_px[0] + 0.5) * k - 0.5,
        (c.principal_point_px[1] + 0.5) * k - 0.5,
    ];
    c.pixel_pitch_um /= k;
    c.width_px = w as u32;
    c.height_px = h as u32;
    Ok(rig)
}

/// Builds the simulator the options describe (the thread, with the rig's placement overridden).
pub fn build_simulator(o: &SimulateOptions) -> Result<Simulator, AppError> {
    let mut rig = scaled_rig(crate::optics::load_rig(&o.rig)?, o.pixel_scale)?;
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
    if let Some(scan) = &o.scan {
        let geometry = scan
            .geometry
            .unwrap_or_else(|| BoxGeometry::api(form, o.pipe));
        let mut cerr = o.connection_errors.clone();
        if let Some(depth) = o.dent_mm {
            // A scan's --dent-mm: mid-way along the full-crest threads, on face 0's fan azimuth.
            cerr.dents.push(Dent {
                axial_mm: 0.5 * geometry.full_crest_end_mm,
                azimuth_deg: rig.laser.fan_azimuths_deg.first().copied().unwrap_or(0.0),
                depth_mm: depth,
                radius_mm: 1.0,
            });
        }
        let thread = InternalThread::new(form, o.pipe, errors)?
            .with_connection(geometry, cerr)
            .context_with(|| "the box of --scan")?;
        return Ok(Simulator::new(&rig, thread, options)?);
    }
    if o.connection_errors != ConnectionErrors::default() {
        return Err(AppError::Invalid(
            "errors along the length (lead drift, local lead, taper change, local height, \
             dents at z, torn crests, chatter, ovality) need --scan: a single frame renders \
             a uniform thread"
                .into(),
        ));
    }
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
    if let Some(scan) = &o.scan {
        if o.ring.is_some() {
            return Err(AppError::Invalid("--scan renders a box, not --ring".into()));
        }
        return render_scan_capture(o, scan, &sim, on_frame);
    }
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
        scan: None,
    })
}

fn render_scan_capture(
    o: &SimulateOptions,
    scan: &ScanRequest,
    sim: &Simulator,
    on_frame: impl FnMut(u64, u64),
) -> Result<SimulateReport, AppError> {
    let opts = ScanOptions {
        range: scan.range,
        frames_per_position: scan.frames_per_position,
        rotate_deg_per_frame: o.rotate_deg_per_frame,
        stage: scan.stage,
        home_mm: scan.home_mm,
        stage_step_mm: crate::sim::scan::STAGE_STEP_MM,
        laser: o.laser,
        truth_azimuth_deg: scan.truth_azimuth_deg,
    };
    let t0 = std::time::Instant::now();
    let summary = render_scan(sim, &opts, &o.out, on_frame)
        .map_err(scan_error)
        .context_with(|| format!("writing scan capture {}", o.out.display()))?;
    let p = &summary.plan;
    Ok(SimulateReport {
        format_version: format_version(),
        kind: CaptureKind::Thread,
        what: format!("{} box, whole threaded length", o.thread),
        frames: summary.manifest.frames_written as usize,
        out: o.out.display().to_string(),
        files: [
            "manifest.json",
            "frames.jsonl",
            "frames/",
            "truth.jsonl",
            "calib.json",
        ]
        .map(String::from)
        .to_vec(),
        render_s: t0.elapsed().as_secs_f64(),
        scan: Some(ScanLayout {
            positions: p.positions_mm.len(),
            travel_mm: [
                p.positions_mm.first().copied().unwrap_or(0.0),
                p.positions_mm.last().copied().unwrap_or(0.0),
            ],
            step_mm: p.step_mm,
            face_view_mm: p.face_view_mm,
            overlap_mm: p.overlap_mm,
            frames_per_position: scan.frames_per_position,
            full_crest_length_mm: summary.connection.as_ref().map(|c| c.full_crest_length_mm),
        }),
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
        scan: None,
    })
}
