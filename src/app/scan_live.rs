//! The live axial scan (`threadgauge scan`): the stage steps the probe along the box, at each
//! position the laser is switched on and a few frames are taken, each frame is measured and
//! written to a scan capture with its commanded and reported stage position, a line per
//! position is reported as it is done, and the connection is stitched at the end.
//!
//! A stage fault, a limit switch or a stop request ends the scan: the laser goes off, the
//! frames already recorded are kept (the capture is finished, with why it stopped), and what
//! was measured is still stitched, marked incomplete.

use crate::acquire::{AcquireConfig, FramePath};
use crate::app::error::AppError;
use crate::app::output::format_version;
use crate::app::scan::{ConnectionReport, ScanCollector};
use crate::base::rig::Rig;
use crate::base::stage::StagePosition;
use crate::base::{Calibration, FrameImage, LaserState};
use crate::capture::{CameraInfo, CaptureWriter, FrameRecord, Manifest, ScanInfo};
use crate::driver::camera::{Camera, Frame, FrameMeta, LaserLine};
use crate::driver::laser::LaserController;
use crate::driver::stage::{Stage, StageError};
use crate::thread::params::ThreadNominal;
use crate::vision::pipeline::{Pipeline, PipelineOptions};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Most positions a scan may have.
pub const MAX_SCAN_POSITIONS: usize = 10_000;

/// The commanded positions of a scan from `from_mm` to `to_mm` (both included, the last one
/// clamped to `to_mm`) in steps of `step_mm`.
pub fn scan_positions(from_mm: f64, to_mm: f64, step_mm: f64) -> Result<Vec<f64>, AppError> {
    if !(from_mm.is_finite() && to_mm.is_finite()) {
        return Err(AppError::Invalid(format!(
            "--from {from_mm} / --to {to_mm}: expected finite positions in mm"
        )));
    }
    if !(step_mm.is_finite() && step_mm > 0.0) {
        return Err(AppError::Invalid(format!(
            "--step {step_mm}: expected a step above 0 mm"
        )));
    }
    let span = (to_mm - from_mm).abs();
    let n = (span / step_mm - 1e-9).ceil() as usize + 1;
    if n > MAX_SCAN_POSITIONS {
        return Err(AppError::Invalid(format!(
            "--from {from_mm} --to {to_mm} --step {step_mm}: {n} positions, more than the \
             {MAX_SCAN_POSITIONS} a scan may have"
        )));
    }
    let dir = if to_mm >= from_mm { 1.0 } else { -1.0 };
    Ok((0..n)
        .map(|k| {
            let z = from_mm + dir * step_mm * k as f64;
            if dir > 0.0 {
                z.min(to_mm)
            } else {
                z.max(to_mm)
            }
        })
        .collect())
}

/// Options of a live scan.
#[derive(Debug, Clone, PartialEq)]
pub struct LiveScanOptions {
    /// Stage id (for the manifest).
    pub stage_id: String,
    /// Camera id (for the manifest).
    pub camera_id: String,
    /// Commanded positions, in scan order, mm of travel.
    pub positions_mm: Vec<f64>,
    /// Frames taken at each position.
    pub frames_per_position: u32,
    /// Acquisitions a position may have: a position whose frames were rejected (no measurement)
    /// takes as many frames again, up to this many tries in all (1: no retake).
    pub max_tries: u32,
    /// Output capture directory (must not hold a capture).
    pub out: PathBuf,
    /// Pipe z of the probe frame's origin at stage travel 0, where known, mm.
    pub probe_origin_at_home_mm: Option<f64>,
    /// Longest a move may take.
    pub move_timeout: Duration,
    /// Longest a frame may take to arrive.
    pub frame_timeout: Duration,
    /// Write the stitched surface here.
    pub ply: Option<PathBuf>,
}

/// One position of a live scan, reported when its frames are measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PositionLine {
    /// [`crate::app::output::OUTPUT_FORMAT_VERSION`].
    #[serde(default = "format_version")]
    pub format_version: u32,
    /// Position index.
    pub position: u32,
    /// Commanded travel, mm.
    pub commanded_mm: f64,
    /// Travel the stage reported after the move, mm.
    pub reported_mm: Option<f64>,
    /// Frames recorded here (every try's).
    pub frames: u32,
    /// Frames measured (at least one section); the others are rejected.
    pub measured: u32,
    /// Acquisitions made here (1: no retake).
    #[serde(default = "one")]
    pub tries: u32,
    /// Frames taken again because frames of an earlier try were rejected.
    #[serde(default)]
    pub retaken: u32,
    /// Teeth found over the frames (all faces).
    pub teeth: usize,
    /// Mean pitch of the measured frames, mm.
    pub pitch_mm: Option<f64>,
    /// Frame errors, in words.
    pub errors: Vec<String>,
}

fn one() -> u32 {
    1
}

/// The result of a live scan (`scan --json`'s last line).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScanSummary {
    /// [`crate::app::output::OUTPUT_FORMAT_VERSION`].
    #[serde(default = "format_version")]
    pub format_version: u32,
    /// The capture written.
    pub out: PathBuf,
    /// Positions planned and done.
    pub positions_planned: usize,
    /// Positions whose frames were recorded.
    pub positions_done: usize,
    /// Frames recorded.
    pub frames_recorded: u64,
    /// Why the scan ended early, where it did (stage fault, limit, stop request).
    pub stopped: Option<String>,
    /// How long the camera's acquisition took to stop, ms, where a stop request (a signal)
    /// cut a position's frames short.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub acquisition_stop_ms: Option<f64>,
    /// `pass`, `fail` or `no measurement`.
    pub verdict: String,
    /// The stitched connection (absent when nothing could be stitched).
    pub connection: Option<ConnectionReport>,
    /// Why nothing could be stitched, where so.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stitch_error: Option<String>,
}

/// What a live scan reports while it runs.
#[derive(Debug, Clone)]
pub enum ScanEvent {
    /// The stage is moving to a position.
    Moving {
        /// Position index.
        position: u32,
        /// Target, mm.
        target_mm: f64,
    },
    /// A position is done.
    Position(PositionLine),
}

/// The devices a live scan drives.
pub struct ScanDevices<'a> {
    /// The stage.
    pub stage: &'a mut dyn Stage,
    /// The camera, configured.
    pub camera: Box<dyn Camera>,
    /// Its laser line (what the camera records as the laser state).
    pub laser_line: LaserLine,
    /// The laser controller, where one is used (on for each position's frames, off for moves).
    pub laser: Option<Arc<LaserController>>,
}

/// Frames a position's acquisition handed over.
type Grabbed = Arc<Mutex<Vec<(FrameImage, FrameMeta)>>>;

/// Frames taken at one position, and how long the frame path took to stop when a stop
/// request cut them short.
type Taken = (Vec<(FrameImage, FrameMeta)>, Option<f64>);

/// Takes `n` frames with the laser on (switched on here; the caller switches it off): the
/// camera is handed to a frame path and back. `Err` says why no frames could be taken.
fn take_frames(
    camera: &mut Option<Box<dyn Camera>>,
    n: u32,
    laser: &Option<Arc<LaserController>>,
    laser_line: &LaserLine,
    stop: &AtomicBool,
    frame_timeout: Duration,
) -> Result<Taken, String> {
    if let Some(l) = laser {
        l.on().map_err(|e| format!("switching the laser on: {e}"))?;
    }
    laser_line.set(LaserState::On);
    let grabbed: Grabbed = Arc::new(Mutex::new(Vec::new()));
    let sink = grabbed.clone();
    let processor = move |f: &Frame| {
        if let Ok(mut v) = sink.lock() {
            v.push((f.to_frame_image(), *f.meta()));
        }
    };
    let cam = camera.take().ok_or("the camera was lost")?;
    let path = FramePath::start(
        cam,
        processor,
        AcquireConfig {
            max_frames: Some(u64::from(n)),
            channel_capacity: 8,
            frame_timeout,
            ..AcquireConfig::default()
        },
        None,
    )
    .map_err(|e| format!("the camera did not start: {e}"))?;
    while !path.acquisition_finished() && !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(5));
    }
    let (cam, stop_ms) = if stop.load(Ordering::Relaxed) {
        let (cam, report) = path.abort();
        (cam, report.stop_ms)
    } else {
        (path.stop().0, None)
    };
    *camera = cam;
    let frames = match grabbed.lock() {
        Ok(mut v) => std::mem::take(&mut *v),
        Err(_) => Vec::new(),
    };
    Ok((frames, stop_ms))
}

/// Runs a live scan with `devices`, measuring with `rig`, `calib` and `nominal`.
pub fn live_scan(
    opts: &LiveScanOptions,
    devices: ScanDevices<'_>,
    rig: &Rig,
    calib: &Calibration,
    nominal: &ThreadNominal,
    stop: &AtomicBool,
    on_event: &mut dyn FnMut(&ScanEvent),
) -> Result<ScanSummary, AppError> {
    if opts.positions_mm.is_empty() {
        return Err(AppError::Invalid("the scan has no position".into()));
    }
    if opts.frames_per_position == 0 {
        return Err(AppError::Invalid(
            "--frames-per-position must be at least 1".into(),
        ));
    }
    let ScanDevices {
        stage,
        camera,
        laser_line,
        laser,
    } = devices;
    let settings = camera.settings();
    let mut pipe = Pipeline::new(calib, rig, nominal, PipelineOptions::default())?;
    let manifest = Manifest {
        rig: Some(rig.clone()),
        thread: Some(nominal.name.clone()),
        scan: Some(ScanInfo {
            stage: opts.stage_id.clone(),
            positions_mm: opts.positions_mm.clone(),
            frames_per_position: opts.frames_per_position,
            probe_origin_at_home_mm: opts.probe_origin_at_home_mm,
            stopped: None,
        }),
        ..Manifest::new(
            "scan",
            CameraInfo {
                id: opts.camera_id.clone(),
                width_px: settings.width_px,
                height_px: settings.height_px,
                bit_depth: settings.pixel_format.bit_depth(),
                exposure_us: settings.exposure_us,
                gain_db: settings.gain_db,
            },
        )
    };
    let mut writer = CaptureWriter::create(&opts.out, manifest)?;
    writer.write_json("calib.json", calib)?;
    let mut collector = ScanCollector::new(
        opts.probe_origin_at_home_mm.unwrap_or(0.0),
        Some(opts.positions_mm.len() as u32),
        opts.ply.is_some(),
    );
    let t0 = Instant::now();
    let mut camera = Some(camera);
    let mut stopped: Option<String> = None;
    let mut done = 0usize;
    let mut frames_recorded = 0u64;
    let mut acquisition_stop_ms: Option<f64> = None;
    let laser_off = |why: &str, stopped: &mut Option<String>| {
        laser_line.set(LaserState::Off);
        if let Some(l) = &laser {
            if let Err(e) = l.off() {
                stopped.get_or_insert_with(|| format!("{why}; switching the laser off: {e}"));
            }
        }
    };
    for (k, &target) in opts.positions_mm.iter().enumerate() {
        if stop.load(Ordering::Relaxed) {
            stopped = Some(format!("stop requested before position {k}"));
            break;
        }
        on_event(&ScanEvent::Moving {
            position: k as u32,
            target_mm: target,
        });
        laser_off("moving", &mut stopped);
        let status = match stage.move_to_until(target, opts.move_timeout, stop) {
            Ok(s) => s,
            Err(StageError::Stopped { .. }) => {
                stopped = Some(format!(
                    "stop requested while moving to position {k} ({target:.3} mm)"
                ));
                break;
            }
            Err(e) => {
                let _ = stage.stop();
                stopped = Some(format!("position {k} ({target:.3} mm): {e}"));
                break;
            }
        };
        let stage_pos = StagePosition {
            index: k as u32,
            commanded_mm: target,
            reported_mm: status.position_mm,
        };
        let mut line = PositionLine {
            format_version: format_version(),
            position: k as u32,
            commanded_mm: target,
            reported_mm: status.position_mm,
            frames: 0,
            measured: 0,
            tries: 0,
            retaken: 0,
            teeth: 0,
            pitch_mm: None,
            errors: Vec::new(),
        };
        let mut pitches = Vec::new();
        // Frames still wanted here: a rejected frame (no measurement) is taken again while the
        // tries last, the stage staying where it is.
        let mut wanted = opts.frames_per_position;
        let mut failed: Option<String> = None;
        while wanted > 0 && line.tries < opts.max_tries.max(1) {
            if line.tries > 0 && stop.load(Ordering::Relaxed) {
                break;
            }
            let frames = match take_frames(
                &mut camera,
                wanted,
                &laser,
                &laser_line,
                stop,
                opts.frame_timeout,
            ) {
                Ok((f, stop_ms)) => {
                    acquisition_stop_ms = acquisition_stop_ms.or(stop_ms);
                    f
                }
                Err(why) => {
                    failed = Some(format!("position {k}: {why}"));
                    break;
                }
            };
            laser_off("position done", &mut stopped);
            if line.tries > 0 {
                line.retaken += frames.len() as u32;
            }
            line.tries += 1;
            let measured_before = line.measured;
            for (img, meta) in frames {
                let rec = FrameRecord {
                    seq: meta.seq,
                    file: String::new(),
                    timestamp_us: meta
                        .host_timestamp
                        .saturating_duration_since(t0)
                        .as_micros() as u64,
                    device_timestamp_ns: meta.device_timestamp_ns,
                    exposure_us: meta.exposure_us,
                    laser: meta.laser,
                    probe_rotation_deg: meta.probe_rotation_deg,
                    stage: Some(stage_pos),
                };
                writer.add_frame(&img, rec)?;
                frames_recorded += 1;
                line.frames += 1;
                match pipe.measure_frame(&img) {
                    Ok(res) => {
                        if let Some(p) = &res.params {
                            line.measured += 1;
                            line.teeth += p.teeth;
                            pitches.push(p.pitch_mm);
                        }
                        collector.add(meta.seq, &stage_pos, meta.probe_rotation_deg, &res, &pipe);
                    }
                    Err(e) => line.errors.push(format!("frame {}: {e}", meta.seq)),
                }
            }
            wanted = wanted.saturating_sub(line.measured - measured_before);
        }
        if line.frames == 0 {
            if let Some(why) = failed {
                // Nothing recorded here: the scan ends before this position.
                stopped = Some(why);
                break;
            }
        }
        if !pitches.is_empty() {
            line.pitch_mm = Some(pitches.iter().sum::<f64>() / pitches.len() as f64);
        }
        done += 1;
        on_event(&ScanEvent::Position(line));
        if let Some(why) = failed {
            stopped = Some(why);
            break;
        }
        if stop.load(Ordering::Relaxed) {
            stopped = Some(format!("stop requested at position {k}"));
            break;
        }
    }
    laser_off("scan ended", &mut stopped);
    if let Some(why) = &stopped {
        writer.set_scan_stopped(why);
    }
    writer.finish()?;
    let (connection, stitch_error) = match collector.finish(nominal) {
        Ok(result) => {
            if let Some(ply) = &opts.ply {
                collector.write_ply(ply, &result)?;
            }
            (
                Some(ConnectionReport {
                    result,
                    error: None,
                }),
                None,
            )
        }
        Err(e) => (None, Some(e.to_string())),
    };
    let verdict = match &connection {
        Some(c) => c
            .result
            .verdict
            .word(c.result.incomplete || stopped.is_some()),
        None => "no measurement",
    };
    Ok(ScanSummary {
        format_version: format_version(),
        out: opts.out.clone(),
        positions_planned: opts.positions_mm.len(),
        positions_done: done,
        frames_recorded,
        stopped,
        acquisition_stop_ms,
        verdict: verdict.into(),
        connection,
        stitch_error,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn positions_cover_the_range_and_end_on_its_end() {
        let p = scan_positions(0.0, 20.0, 6.0).expect("positions");
        assert_eq!(p, vec![0.0, 6.0, 12.0, 18.0, 20.0]);
        let p = scan_positions(10.0, 0.0, 5.0).expect("positions");
        assert_eq!(p, vec![10.0, 5.0, 0.0]);
        assert_eq!(scan_positions(3.0, 3.0, 1.0).expect("one"), vec![3.0]);
        assert!(scan_positions(0.0, 1.0, 0.0).is_err());
        assert!(scan_positions(0.0, 1e9, 1e-3).is_err());
        assert!(scan_positions(f64::NAN, 1.0, 1.0).is_err());
    }
}

/// Options of `threadgauge scan`.
#[derive(Debug, Clone, PartialEq)]
pub struct ScanOptions {
    /// Stage id (`sim[:...]`, `tgc:PORT`, `grbl:PORT`).
    pub stage: String,
    /// Camera id (`sim` follows the `sim` stage through the twin's whole box).
    pub camera: String,
    /// Laser controller port or `emulator`; None: no laser (the `sim` camera is lit anyway).
    pub laser: Option<String>,
    /// Rig file.
    pub rig: PathBuf,
    /// Calibration file (required except with the `sim` camera, which uses the twin's own).
    pub calib: Option<PathBuf>,
    /// Thread form.
    pub thread: String,
    /// First position, mm of travel.
    pub from_mm: f64,
    /// Last position, mm of travel.
    pub to_mm: f64,
    /// Step, mm.
    pub step_mm: f64,
    /// Frames per position.
    pub frames_per_position: u32,
    /// Output capture directory.
    pub out: PathBuf,
    /// Pipe z of the probe frame's origin at travel 0 (None: the twin's, or unknown).
    pub origin_mm: Option<f64>,
    /// Write the stitched surface here.
    pub ply: Option<PathBuf>,
    /// Overwrite an existing PLY file.
    pub force: bool,
    /// Longest a move may take, seconds.
    pub move_timeout_s: f64,
    /// The `sim` camera: probe turn between the frames of a position, degrees.
    pub sim_rotate_deg_per_frame: f64,
    /// The `sim` camera: fraction of the rig camera's resolution rendered.
    pub sim_pixel_scale: f64,
    /// The `sim` camera: pipe z of the prism base at stage travel 0, mm.
    pub sim_home_mm: f64,
    /// The `sim` camera: laser dropouts (dark exposures) at given stage positions.
    pub sim_laser_dropouts: Vec<LaserDropout>,
    /// Acquisitions a position may have, retakes of rejected frames included (1: no retake).
    pub max_tries: u32,
}

/// A laser dropout of the twin: the first `frames` exposures after the stage arrives at
/// travel `at_mm` (within 0.01 mm) are dark, as if the laser had not emitted (a loose
/// connector, a controller that stutters); later exposures there, and a retake, are lit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LaserDropout {
    /// Stage travel, mm.
    pub at_mm: f64,
    /// Dark exposures after each arrival there.
    pub frames: u32,
}

impl LaserDropout {
    /// How close to `at_mm` the stage must be, mm.
    pub const WINDOW_MM: f64 = 0.01;

    /// Parses `Z_MM:FRAMES` (e.g. `35.3:2`).
    pub fn parse(s: &str) -> Result<LaserDropout, AppError> {
        let bad = || {
            AppError::Invalid(format!(
                "laser dropout {s:?}: expected Z_MM:FRAMES (stage travel in mm, dark exposures), e.g. 35.3:2"
            ))
        };
        let (z, n) = s.split_once(':').ok_or_else(bad)?;
        let at_mm: f64 = z.trim().parse().map_err(|_| bad())?;
        let frames: u32 = n.trim().parse().map_err(|_| bad())?;
        if !at_mm.is_finite() || frames == 0 {
            return Err(bad());
        }
        Ok(LaserDropout { at_mm, frames })
    }
}

impl ScanOptions {
    /// Options with the defaults of the command line.
    pub fn new(stage: String, camera: String, rig: PathBuf, out: PathBuf) -> ScanOptions {
        ScanOptions {
            stage,
            camera,
            laser: None,
            rig,
            calib: None,
            thread: "api-10rd".into(),
            from_mm: 0.0,
            to_mm: 0.0,
            step_mm: 6.0,
            frames_per_position: 4,
            out,
            origin_mm: None,
            ply: None,
            force: false,
            move_timeout_s: 60.0,
            sim_rotate_deg_per_frame: 5.0,
            sim_pixel_scale: 1.0,
            sim_home_mm: crate::sim::scan::HOME_PRISM_Z_MM,
            sim_laser_dropouts: Vec::new(),
            max_tries: 1,
        }
    }
}

/// The twin's camera in a scan: renders the whole box at the `sim` stage's true carriage pose,
/// frames at one position turned `rotate_deg_per_frame` apart.
struct StageFollowingRenderer {
    sim: crate::sim::Simulator,
    handle: crate::sim::stage_driver::SimStageHandle,
    home_mm: f64,
    rotate_deg_per_frame: f64,
    dropouts: Vec<LaserDropout>,
    last: Option<crate::base::stage::CarriagePose>,
    turn: u32,
    rotation: f64,
}

impl crate::sim::camera::SimRenderer for StageFollowingRenderer {
    fn size(&self) -> (u32, u32) {
        let c = &self.sim.rig().camera;
        (c.width_px, c.height_px)
    }

    fn render_lit(&mut self, seq: u64, format: crate::driver::camera::PixelFormat, dst: &mut [u8]) {
        let stage = self.handle.pose().unwrap_or_default();
        if self.last != Some(stage) {
            self.last = Some(stage);
            self.turn = 0;
        }
        self.rotation = self.rotate_deg_per_frame * f64::from(self.turn);
        let turn = self.turn;
        self.turn += 1;
        let travel = self.handle.position_mm();
        let dark = self.dropouts.iter().any(|d| {
            turn < d.frames
                && travel.is_some_and(|t| (t - d.at_mm).abs() <= LaserDropout::WINDOW_MM)
        });
        if dark {
            dark_frame(format, dst);
            return;
        }
        let carriage = crate::sim::scan::true_carriage(&self.sim, &stage);
        let pose = crate::sim::scan::probe_pose(&self.sim, &carriage, self.home_mm, self.rotation);
        let (image, _truth) = self.sim.render_frame_at(seq, &pose, true);
        // The pool sizes `dst` for the sensor, so this cannot be short.
        let _ = crate::driver::camera::pixel::image_to_frame(&image, format, dst);
    }

    fn probe_rotation_deg(&self, _seq: u64) -> Option<f64> {
        Some(self.rotation)
    }
}

/// A dark exposure (the laser did not emit): the twin camera's black level.
fn dark_frame(format: crate::driver::camera::PixelFormat, dst: &mut [u8]) {
    let dn8 = crate::sim::camera::DARK_LEVEL_DN8;
    match format {
        crate::driver::camera::PixelFormat::Mono8 => dst.fill(dn8),
        f => {
            let v = u16::from(dn8) << f.bit_depth().saturating_sub(8);
            for c in dst.chunks_exact_mut(2) {
                c.copy_from_slice(&v.to_le_bytes());
            }
        }
    }
}

/// Runs `threadgauge scan`: opens the stage, the camera and the laser, homes the stage if it
/// is not homed, scans, and closes the laser.
pub fn scan(
    opts: &ScanOptions,
    stop: &AtomicBool,
    on_event: &mut dyn FnMut(&ScanEvent),
) -> Result<ScanSummary, AppError> {
    use crate::app::laser::{EmulatorWiring, LaserSession};
    use crate::driver::stage::AxisState;
    crate::capture::check_new_dir(&opts.out)?;
    if let Some(ply) = &opts.ply {
        if ply.exists() && !opts.force {
            return Err(AppError::exists("PLY file", ply));
        }
    }
    if !(opts.move_timeout_s.is_finite() && opts.move_timeout_s > 0.0) {
        return Err(AppError::Invalid(format!(
            "--move-timeout-s {}: expected a positive number of seconds",
            opts.move_timeout_s
        )));
    }
    let positions = scan_positions(opts.from_mm, opts.to_mm, opts.step_mm)?;
    let nominal = crate::app::measure::thread_nominal(&opts.thread)?;
    let laser = match &opts.laser {
        Some(p) => Some(
            LaserSession::open(p, EmulatorWiring::default())
                .map_err(|e| AppError::Invalid(format!("--laser {p}: {e}")))?,
        ),
        None => None,
    };
    let stage_err = |e: crate::driver::stage::StageError| {
        AppError::Invalid(format!("--stage {}: {e}", opts.stage))
    };
    // The board's axis shares the laser's link when both name the same port.
    let shared = match (&laser, opts.stage.strip_prefix("tgc:"), &opts.laser) {
        (Some(l), Some(port), Some(lp)) if port == lp => Some(
            crate::driver::stage::tgc::TgcStage::from_controller(l.controller.clone())
                .map_err(stage_err)?,
        ),
        _ => None,
    };
    let mut opened = match shared {
        Some(s) => crate::app::stages::OpenedStage {
            stage: Box::new(s),
            twin: None,
        },
        None => crate::app::stages::open(&opts.stage).map_err(stage_err)?,
    };
    let (camera, rig, calib): (Box<dyn Camera>, Rig, Calibration) = if opts.camera == "sim" {
        let handle = opened.twin.clone().ok_or_else(|| {
            AppError::Invalid(
                "--camera sim in a scan renders the twin's box at the twin stage's pose: it \
                 needs --stage sim"
                    .into(),
            )
        })?;
        let mut so = crate::app::simulate::SimulateOptions::new(opts.rig.clone(), opts.out.clone());
        so.thread = opts.thread.clone();
        so.pixel_scale = opts.sim_pixel_scale;
        so.scan = Some(crate::app::simulate::ScanRequest::full());
        let sim = crate::app::simulate::build_simulator(&so)?;
        let rig = sim.rig().clone();
        let calib = match &opts.calib {
            Some(p) => Calibration::load(p)?,
            None => crate::optics::true_calibration(&rig),
        };
        let renderer = StageFollowingRenderer {
            sim,
            handle,
            home_mm: opts.sim_home_mm,
            rotate_deg_per_frame: opts.sim_rotate_deg_per_frame,
            dropouts: opts.sim_laser_dropouts.clone(),
            last: None,
            turn: 0,
            rotation: 0.0,
        };
        let cam = crate::sim::camera::SimCamera::new(crate::sim::camera::SimOptions {
            renderer: Some(Box::new(renderer)),
            ..crate::sim::camera::SimOptions::default()
        })
        .map_err(|e| AppError::Invalid(format!("--camera sim: {e}")))?;
        (Box::new(cam), rig, calib)
    } else {
        let rig = crate::optics::load_rig(&opts.rig)?;
        let calib_path = opts.calib.as_ref().ok_or_else(|| {
            AppError::Invalid(format!(
                "--camera {}: --calib FILE is required (only the sim camera has its own)",
                opts.camera
            ))
        })?;
        let calib = Calibration::load(calib_path)?;
        let mut cam = crate::app::cameras::registry()
            .open(&opts.camera)
            .map_err(|e| AppError::Invalid(format!("--camera {}: {e}", opts.camera)))?;
        cam.configure(&crate::driver::camera::CameraConfig::default())
            .map_err(|e| AppError::Invalid(format!("--camera {}: {e}", opts.camera)))?;
        (cam, rig, calib)
    };
    let origin = opts.origin_mm.or_else(|| {
        opened
            .twin
            .as_ref()
            .map(|_| opts.sim_home_mm - rig.prism.height_mm)
    });
    let status = opened.stage.status().map_err(stage_err)?;
    if status.state == AxisState::NotHomed {
        opened
            .stage
            .home(Duration::from_secs_f64(opts.move_timeout_s))
            .map_err(stage_err)?;
    }
    let laser_line = LaserLine::new(LaserState::Unknown);
    let mut camera = camera;
    camera.attach_laser(laser_line.clone());
    let live = LiveScanOptions {
        stage_id: opts.stage.clone(),
        camera_id: opts.camera.clone(),
        positions_mm: positions,
        frames_per_position: opts.frames_per_position,
        max_tries: opts.max_tries,
        out: opts.out.clone(),
        probe_origin_at_home_mm: origin,
        move_timeout: Duration::from_secs_f64(opts.move_timeout_s),
        frame_timeout: Duration::from_secs(30),
        ply: opts.ply.clone(),
    };
    let devices = ScanDevices {
        stage: opened.stage.as_mut(),
        camera,
        laser_line,
        laser: laser.as_ref().map(|l| l.controller.clone()),
    };
    let result = live_scan(&live, devices, &rig, &calib, &nominal, stop, on_event);
    let closed = laser.map(LaserSession::close).transpose();
    let summary = result?;
    closed.map_err(|e| AppError::Invalid(format!("closing the laser: {e}")))?;
    Ok(summary)
}
