//! Recording a capture session to disk: camera (and optionally the laser, held on), the frame
//! path with the capture writer as its processor, the manifest completed at the end.

use crate::acquire::{AcqEvent, AcquireConfig, FramePath, StatsReport};
use crate::app::laser::{EmulatorWiring, LaserSession, LaserSessionError, EMULATOR_PORT};
use crate::app::output::OUTPUT_FORMAT_VERSION;
use crate::app::rig::{enable_fake, FrameAccounting};
use crate::base::LaserState;
use crate::capture::{
    check_new_dir, BackgroundWriter, CameraInfo, CaptureError, CaptureWriter, FrameRecord, Manifest,
};
use crate::driver::camera::{CameraConfig, CameraError, Frame, LaserLine, PixelFormat};
use crate::driver::laser::LaserError;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Errors of a recording.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The options are out of range or contradict each other.
    #[error("{0}")]
    Options(String),
    /// The camera failed.
    #[error(transparent)]
    Camera(#[from] CameraError),
    /// The capture could not be written.
    #[error(transparent)]
    Capture(#[from] CaptureError),
    /// The laser session failed.
    #[error(transparent)]
    Laser(#[from] LaserSessionError),
    /// Switching the laser on failed.
    #[error("switching the laser on: {0}")]
    LaserOn(LaserError),
}

/// Options of a recording.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RecordOptions {
    /// Camera id.
    pub camera: String,
    /// Laser controller port or `emulator` (switched on for the session); `None`: no laser.
    pub laser: Option<String>,
    /// Frames to record.
    pub frames: u64,
    /// Output capture directory (must not hold a capture).
    pub out: PathBuf,
    /// Exposure time, µs.
    pub exposure_us: Option<f64>,
    /// Gain, dB.
    pub gain_db: Option<f64>,
    /// Frame rate, frames per second.
    pub fps: Option<f64>,
    /// Pixel bit depth: 8, 12 or 16.
    pub bit_depth: Option<u8>,
    /// Enable libaravis's in-process Fake camera.
    pub fake: bool,
    /// With the emulated laser: its state changes as JSON lines to this file.
    pub emulator_json: Option<PathBuf>,
}

/// The result of a recording (`record --json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordSummary {
    /// Output format version.
    pub format_version: u32,
    /// The capture directory.
    pub out: PathBuf,
    /// The camera id.
    pub camera: String,
    /// Frames asked for.
    pub frames_requested: u64,
    /// Frames written to the capture.
    pub frames_recorded: u64,
    /// Frames acquired but not written (dropped by the frame path, or a write error).
    pub frames_failed: u64,
    /// Frames dropped because the capture writer's queue was full.
    #[serde(default)]
    pub dropped_writer: u64,
    /// Frames written as uncompressed PNG because the encoders had fallen behind (the
    /// writer's queue over half full).
    #[serde(default)]
    pub frames_stored: u64,
    /// The first write error, where there was one.
    #[serde(default)]
    pub first_error: Option<String>,
    /// The manifest is marked complete.
    pub complete: bool,
    /// The frame path's accounting.
    pub accounting: FrameAccounting,
    /// The first write errors (at most 5).
    pub write_errors: Vec<String>,
    /// A stop request ended the recording early.
    pub stopped: bool,
    /// The frame path's full report; not part of the JSON.
    #[serde(skip)]
    pub report: StatsReport,
}

/// Progress of a recording, sent every 50 ms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecordProgress {
    /// Frames written so far.
    pub written: u64,
    /// Frames asked for.
    pub requested: u64,
}

/// What a recording tells its caller while it runs.
#[derive(Debug, Clone)]
pub enum RecordEvent {
    /// Frames written so far.
    Progress(RecordProgress),
    /// Something the acquisition reported.
    Acquisition(AcqEvent),
}

/// Frames the capture writer's queue holds: about 256 MiB of frames (0.85 s of 1440x1080
/// 8-bit frames at 200 fps, to ride out a slow disk sync), 4 to 512.
pub fn writer_queue_frames(frame_bytes: usize) -> usize {
    ((256 << 20) / frame_bytes.max(1)).clamp(4, 512)
}

/// Records `opts.frames` frames into `opts.out` (or fewer, on `stop` or the camera's end).
pub fn record(
    opts: &RecordOptions,
    stop: &AtomicBool,
    on_event: &mut dyn FnMut(RecordEvent),
) -> Result<RecordSummary, RecordError> {
    check_new_dir(&opts.out)?;
    if opts.frames == 0 {
        return Err(RecordError::Options("--frames must be at least 1".into()));
    }
    if opts.emulator_json.is_some() && opts.laser.as_deref() != Some(EMULATOR_PORT) {
        return Err(RecordError::Options(
            "--emulator-json needs --laser emulator".into(),
        ));
    }
    enable_fake(opts.fake);
    let pixel_format = match opts.bit_depth {
        None => None,
        Some(b) => Some(PixelFormat::from_bit_depth(b).ok_or_else(|| {
            RecordError::Options(format!("--bit-depth {b}: expected 8, 12 or 16"))
        })?),
    };
    let mut cam = crate::app::cameras::registry().open(&opts.camera)?;
    let settings = cam.configure(&CameraConfig {
        exposure_us: opts.exposure_us,
        gain_db: opts.gain_db,
        pixel_format,
        frame_rate_hz: opts.fps,
        ..CameraConfig::default()
    })?;
    let laser_line = LaserLine::new(LaserState::Unknown);
    cam.attach_laser(laser_line.clone());
    let laser = match &opts.laser {
        Some(p) => {
            let wiring = EmulatorWiring {
                json: opts.emulator_json.clone(),
                camera_input: None,
            };
            let l = LaserSession::open(p, wiring)?;
            if let Err(e) = l.controller.on() {
                let _ = l.close();
                return Err(RecordError::LaserOn(e));
            }
            laser_line.set(LaserState::On);
            Some(l)
        }
        None => None,
    };
    let result = record_frames(opts, cam, &settings, stop, on_event);
    let closed = laser.map(LaserSession::close).transpose();
    let summary = result?;
    closed?;
    Ok(summary)
}

/// Records from a camera already opened and configured (`settings`), without a laser: what
/// [`record`] does once its camera is set up (benchmarks use it with a looping replay).
pub fn record_frames(
    opts: &RecordOptions,
    cam: Box<dyn crate::driver::camera::Camera>,
    settings: &crate::driver::camera::ActiveSettings,
    stop: &AtomicBool,
    on_event: &mut dyn FnMut(RecordEvent),
) -> Result<RecordSummary, RecordError> {
    let manifest = Manifest::new(
        "record",
        CameraInfo {
            id: opts.camera.clone(),
            width_px: settings.width_px,
            height_px: settings.height_px,
            bit_depth: settings.pixel_format.bit_depth(),
            exposure_us: settings.exposure_us,
            gain_db: settings.gain_db,
        },
    );
    let writer = CaptureWriter::create(&opts.out, manifest)?;
    let frame_bytes = settings.width_px as usize
        * settings.height_px as usize
        * settings.pixel_format.bytes_per_pixel();
    let encoders = std::thread::available_parallelism().map_or(1, |n| n.get().min(4));
    let writer = BackgroundWriter::start(writer, writer_queue_frames(frame_bytes), encoders)?;
    let feeder = writer.feeder();
    let t0 = Instant::now();
    // The processing thread only copies each frame and hands it to the writer's queue (never
    // blocking: a full queue drops the frame, counted as dropped_writer); PNG encoding, file
    // writes and syncs happen on the writer's own threads.
    let processor = move |f: &Frame| {
        let m = f.meta();
        let rec = FrameRecord {
            seq: m.seq,
            file: String::new(),
            timestamp_us: m.host_timestamp.saturating_duration_since(t0).as_micros() as u64,
            device_timestamp_ns: m.device_timestamp_ns,
            exposure_us: m.exposure_us,
            laser: m.laser,
            probe_rotation_deg: m.probe_rotation_deg,
            stage: None,
        };
        feeder.push(f.to_frame_image(), rec);
    };
    let path = FramePath::start(
        cam,
        processor,
        AcquireConfig {
            max_frames: Some(opts.frames),
            channel_capacity: 8,
            frame_timeout: Duration::from_secs(2),
            ..AcquireConfig::default()
        },
        None,
    )?;
    let progress = |on: &mut dyn FnMut(RecordEvent)| {
        on(RecordEvent::Progress(RecordProgress {
            written: writer.counts().written,
            requested: opts.frames,
        }))
    };
    while !path.acquisition_finished() && !stop.load(Ordering::Relaxed) {
        for ev in path.events().try_iter() {
            on_event(RecordEvent::Acquisition(ev));
        }
        progress(on_event);
        std::thread::sleep(Duration::from_millis(50));
    }
    let stopped = stop.load(Ordering::Relaxed);
    for ev in path.events().try_iter() {
        on_event(RecordEvent::Acquisition(ev));
    }
    // Also on a stop request: acquisition ends within the frame path's stop slice, and the
    // few frames already queued (8 at most) are written, not lost.
    let (_, report) = path.stop();
    progress(on_event);
    // Frames the frame path dropped never reached the writer: counted as failed.
    let (counts, manifest) = writer.finish(report.dropped())?;
    on_event(RecordEvent::Progress(RecordProgress {
        written: counts.written,
        requested: opts.frames,
    }));
    Ok(RecordSummary {
        format_version: OUTPUT_FORMAT_VERSION,
        out: opts.out.clone(),
        camera: opts.camera.clone(),
        frames_requested: opts.frames,
        frames_recorded: manifest.frames_written,
        frames_failed: manifest.frames_failed,
        dropped_writer: manifest.dropped_writer,
        frames_stored: counts.stored,
        first_error: manifest.first_error,
        complete: manifest.complete,
        accounting: (&report).into(),
        write_errors: counts.errors,
        stopped,
        report,
    })
}
